// Structural couplings and masses added by code (family "structural_coupling").
//
// The lumped structure itself: masses (inertia J, absolute viscous damping c_abs) and
// elements joining two masses (stiffness k, relative damping c, speed ratio g, the
// frame k and c are written in). AddCompliantMass is the family as an effect: a mass on
// a compliant element attached to any existing mass (a test-bed shaft, a sensor disc on
// its mount, a clutch, a tyre), optionally the new encoder body. Its null is a limit:
// k → ∞ lumps the new inertia onto the mass it hangs on (J/g²), the difference falling
// as 1/k; the element's stiffness entry states it in `null_limit`.
#pragma once

#include <string>

#include "model/extensions/family.h"

namespace flywheel {

struct MassSpec {
  std::string name;
  double inertia = 0.0;           // J [kg m²] > 0
  double absolute_damping = 0.0;  // c_abs [N m s/rad] ≥ 0
};

struct ElementSpec {
  std::string name;
  int from = -1, to = -1;   // mass indices
  double stiffness = 0.0;   // k [N m/rad] ≥ 0 (0: a neutral relative angle)
  double damping = 0.0;     // c [N m s/rad] ≥ 0
  double ratio = 1.0;       // g = ω_from/ω_to
  bool frame_to = false;    // k and c in `to`'s angle
  bool rigid_null = false;  // a structural extension: its null is the rigid limit
};

// Adds a mass (entries mass.<name>.inertia, log; mass.<name>.absolute_damping, linear)
// and returns its index. The model must be finalised (Finalize) before use.
int AddMass(EngineModel* m, const MassSpec& spec);
// Adds an element (entries element.<name>.stiffness, log, or linear from 0 when k = 0;
// element.<name>.damping, linear) and returns its index.
int AddElement(EngineModel* m, const ElementSpec& spec);

// A new mass on a compliant element to an existing mass, finalised.
struct CompliantMassSpec {
  MassSpec mass;
  std::string attach_to;  // existing mass
  std::string element;    // element name (default: "<attach_to>-<mass>")
  double stiffness = 1e6, damping = 0.0, ratio = 1.0;
  bool encoder = false;  // the new mass becomes the encoder body
};
// Returns the new element's index. Throws std::invalid_argument on an unknown mass.
int AddCompliantMass(EngineModel* m, const CompliantMassSpec& spec);

struct StructuralFamily : FamilyBase {
  static FamilyInfo Info();
};

}  // namespace flywheel
