// The lumped crankshaft model, eqs. (2.14)–(2.21) of the thesis (model stage).
//
// Structure (fixed once built, read-only, shareable between threads):
//   masses     rotating inertias J_i; absolute (viscous, to ground) damping c_i
//   elements   (from, to) pairs with stiffness k, viscous damping c and a speed ratio g
//              (g = ω_from/ω_to; 1 for a shaft, the gear ratio for a gear stage).
//              Deflection, in the angle of `from`: Δ = θ_from − g·θ_to.
//              Element torque T = k·Δ + c·Δ̇ acts −T on `from` and +g·T on `to`,
//              which is what V = ½kΔ² and D = ½cΔ̇² give: K and C stay symmetric.
//              Elements form a tree or any connected graph, not only a chain.
//   cylinders  each acts on one mass, with firing phase ψ (rad): its own angle is
//              φ = θ_mass − ψ (0 at its firing TDC).
//   load       the load torque T_L acts on one mass; T_L > 0 brakes (torque −T_L).
//   encoder    the body whose angle is the independent variable of angle-domain
//              signals (the flywheel, or the measurement disc where modelled).
//
// Per cylinder on mass i (statically equivalent rod, eqs. 2.2–2.4, 2.9–2.11):
//   J_i(θ) += m_B r² + m_A s'(φ)²                       varying inertia (2.19)
//   τ_i    += A_p s'(φ) p_g(φ) − m_A s'(φ) s''(φ) ω_i²   gas torque (2.14), T_m,2 (2.18)
// and  J(θ) θ̈ = −Kθ − Cθ̇ + T_m,2 + T_g − T_L e_load       (2.20)
// J(θ) is diagonal and K, C are applied element by element: no dense solve.
//
// Gas pressure of cylinder c:
//   p_g = s·(1 + g_c)·p_ref(φ − δ − δ_c) + o + o_c − p_crankcase
// s = pressure.scale, δ = pressure.shift, o = pressure.offset; g_c, δ_c, o_c the
// cylinder's deviations (null 0).
//
// Every extension of the simple model is an effect family in model/extensions/ (its
// structure in EngineModel::ext_data, its values in Resolved::ext, its terms in the
// stages of Torques): see model/extensions/catalogue.h.
#pragma once

#include <string>
#include <vector>

#include "model/extensions/catalogue.h"
#include "model/kinematics.h"
#include "model/parameters.h"
#include "model/pressure.h"

namespace flywheel {

struct Mass {
  std::string name;
  int inertia = -1;           // registry index of J [kg m²]
  int absolute_damping = -1;  // registry index of c_abs [N m s/rad]
};

// Element laws (kLinear: T = kΔ + cΔ̇; the others: model/extensions/damper_law.h).
struct Element {
  std::string name;
  int from = -1, to = -1;  // mass indices
  double ratio = 1.0;      // g = ω_from / ω_to (structure, not a parameter)
  int stiffness = -1;      // registry index of k [N m/rad]
  int damping = -1;        // registry index of c [N m s/rad]
  // Which body's angle k and c are written in. false: `from`'s (Δ = θ_from − g θ_to,
  // T acts −T on from, +g T on to). true: `to`'s (Δ = θ_from/g − θ_to, T acts −T/g on
  // from, +T on to) — natural for a shaft downstream of a gear stage, such as drive
  // shafts after the final drive. Both come from V = ½kΔ², D = ½cΔ̇²: K, C symmetric.
  bool frame_to = false;
  ElementLaw law = ElementLaw::kLinear;
  int k2 = -1;              // [N m rad^-1/2], null 0 (kNonlinearDamper)
  int c2 = -1;              // [N m s² rad^-2], null 0 (kNonlinearDamper)
  double eps_angle = 1e-2;  // ε [rad] regularisation of the √ term
  double eps_speed = 1e-1;  // ε_v [rad/s] regularisation of the Δ̇² term
  int curve = -1;           // index into EngineModel::curves (kStaged)
  int curve_gain = -1;      // registry index of g [-], null 0 (kStaged)

  // Δ = a·θ_from − b·θ_to in the element's frame: (a, b) = (1, g) or (1/g, 1).
  double a() const { return frame_to ? 1.0 / ratio : 1.0; }
  double b() const { return frame_to ? 1.0 : ratio; }
};

struct Cylinder {
  std::string name;
  int mass = -1;             // mass the throw belongs to
  double phase = 0.0;        // ψ [rad]: crank angle of its firing TDC after cylinder 1's
  int pressure_gain = -1;    // g_c [-], null 0
  int pressure_offset = -1;  // o_c [Pa], null 0
  int pressure_shift = -1;   // δ_c [rad], null 0
};

// Geometry registry indices (shared by all cylinders).
struct GeometryParams {
  int bore = -1;                // [m]
  int stroke = -1;              // [m], crank radius r = stroke/2
  int conrod_length = -1;       // [m]
  int reciprocating_mass = -1;  // m_A [kg] per cylinder
  int rotating_mass = -1;       // m_B [kg] per cylinder, at crank-pin radius
};

struct PressureParams {
  int scale = -1;   // s [-]
  int offset = -1;  // o [Pa]
  int shift = -1;   // δ [rad]
};

class EngineModel {
 public:
  std::string name;
  std::string description;
  ParameterRegistry registry;
  std::vector<Mass> masses;
  std::vector<Element> elements;
  std::vector<Cylinder> cylinders;
  GeometryParams geometry;
  PressureParams pressure;
  std::vector<StageCurve> curves;  // staged element laws
  // Each effect family's structure (model/extensions/), by FamilyData<F>(model).
  Families::DataTuple ext_data;
  int load_mass = -1;
  int encoder_mass = -1;

  // Call after filling the structure: checks connectivity, derives the kinematic
  // speed ratios and the state layout. Throws std::invalid_argument on a structural
  // error (self-loop, disconnected masses, inconsistent gear ratios in a loop).
  void Finalize();

  int num_masses() const { return static_cast<int>(masses.size()); }
  // Index of the mass called `name`, or −1.
  int mass_index(const std::string& name) const {
    for (int i = 0; i < num_masses(); ++i)
      if (masses[i].name == name) return i;
    return -1;
  }
  int num_states() const { return 2 * num_masses(); }
  // Speed of mass i relative to the encoder body in rigid rotation (ρ_e = 1).
  double rho(int i) const { return rho_[i]; }
  const std::vector<double>& rho() const { return rho_; }

  // Angle-domain state layout (independent variable: encoder angle θ_e):
  //   q_i = θ_i − ρ_i θ_e for every mass but the encoder (N−1 entries),
  //   ω_i for every mass (N entries), then time t. Size 2N.
  int q_index(int mass) const { return q_index_[mass]; }  // −1 for the encoder
  int omega_index(int mass) const { return num_masses() - 1 + mass; }
  int time_index() const { return 2 * num_masses() - 1; }
  // Number of cycle-map unknowns (q and ω): 2N − 1.
  int num_section_states() const { return 2 * num_masses() - 1; }

 private:
  std::vector<double> rho_;
  std::vector<int> q_index_;
};

// Operating-point inputs that are not registry parameters.
struct OperatingInputs {
  const PressureSet* pressure = nullptr;  // may be null if there are no cylinders
  double load_torque = 0.0;               // T_L [N m], > 0 brakes
  double friction_scale = 1.0;            // multiplies every absolute damping
  // Per cylinder, the pressure trace's interval found last (PeriodicHermite::EvalHinted),
  // carried from one right-hand side to the next by an integrator that owns the array
  // (one per thread); null: looked up afresh.
  int* pressure_hint = nullptr;
};

// Parameter values pulled out of a value vector once per evaluation point: the
// simple model's, the common inputs families may set, and each family's own values.
template <typename T>
struct Resolved {
  std::vector<T> J, c_abs, k, c;  // per mass / per element
  T r, l, area, m_a, m_b;         // geometry
  T p_scale, p_offset, p_shift;   // pressure
  std::vector<T> g_c, o_c, d_c;   // per cylinder (cylinder_deviation)
  T angle_offset;                 // forcing sees θ − angle_offset (sensor_offset)
  T load, friction_scale;
  Families::ValuesTuple<T> ext;  // per family (FamilyValues<F>)
  bool ext_active = false;       // some family has terms in Torques' stages
  // One sin/cos for all throws: cylinder c's angle is cylinder 0's rotated by
  // −(ψ_c − ψ_0) (cos/sin here) and by the twist between their masses (a short series
  // while it is below 0.01 rad). false: sin and cos per throw (the reference path).
  bool shared_trig = true;
  std::vector<double> dpsi_cos, dpsi_sin;  // per cylinder
};

template <typename T>
Resolved<T> Resolve(const EngineModel& m, const T* p, const OperatingInputs& in);

// Torques τ(θ, ω) on every mass and the diagonal of J(θ) (everything in eq. 2.20 and
// every extension). Optional: element torques.
template <typename T>
void Torques(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in, const T* theta, const T* omega,
             T* tau, T* j_diag, T* element_torque = nullptr);

// Time derivatives of the speeds given absolute angles θ and speeds ω:
// ω̇ = J(θ)⁻¹ τ(θ, ω). Optional outputs: the diagonal of J(θ) and the element torques.
template <typename T>
void Accelerations(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in, const T* theta,
                   const T* omega, T* domega, T* j_diag = nullptr, T* element_torque = nullptr);

// Right-hand side in the angle domain: dy/dθ_e for the state layout above.
// Returns false if the encoder speed is not positive (the angle map breaks down).
template <typename T>
bool AngleRhs(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in, double theta_e, const T* y, T* dy);

// Absolute angles and speeds from an angle-domain state at θ_e.
template <typename T>
void Unpack(const EngineModel& m, double theta_e, const T* y, T* theta, T* omega);

// Mean inertias (J_i plus the cycle-mean of the crank-slider terms) [kg m²].
std::vector<double> MeanInertias(const EngineModel& m, const std::vector<double>& p);

// Kinetic energy ½ Σ J_i(θ) ω_i² and potential energy ½ Σ k Δ² [J].
double KineticEnergy(const EngineModel& m, const std::vector<double>& p, const double* theta, const double* omega);
double PotentialEnergy(const EngineModel& m, const std::vector<double>& p, const double* theta);

// Cycle-mean torque on each mass along rigid rotation at encoder speed w (θ_i = ρ_i θ_e,
// ω_i = ρ_i w), with the viscous absolute damping and the load left out: gas torque,
// auxiliary torques and the non-viscous friction terms [N m].
std::vector<double> MeanRigidTorque(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in,
                                    double w, int samples = 2880);

// Torque of element e at deflection d and rate dd (kΔ + cΔ̇ and every family's term);
// T may be another scalar than P's (orbit tangents: Jets of doubles). Its potential
// energy, and its tangent stiffness for the linear model.
template <typename T, typename S>
T ElementTorque(const EngineModel& m, const Resolved<S>& P, int e, const T& d, const T& dd);
double ElementPotential(const EngineModel& m, const std::vector<double>& p, int e, double d);
double ElementTangentStiffness(const EngineModel& m, const std::vector<double>& p, int e);

// Σ of every family's power [W] at (θ, ω) (the energy balance's extension work).
double ExtensionPower(const EngineModel& m, const Resolved<double>& P, const OperatingInputs& in, const double* theta,
                      const double* omega);
// Whether any family makes the model nonlinear in (θ, ω).
bool HasNonlinearFamily(const EngineModel& m);

// Counts right-hand-side evaluations (double, per thread) for benchmarks.
long long& RhsEvaluationCounter();

}  // namespace flywheel

#include "model/engine_impl.h"

namespace flywheel {

// Exact Jacobians of the angle-domain right-hand side at (θ_e, y, p), by forward-mode
// differentiation (ceres::Jet, chunks of 8) of the same templated code that the
// integrator evaluates:
//   dfdy (2N × 2N) = ∂f/∂y,   dfdp (2N × P) = ∂f/∂p for every registry parameter.
// Either output may be null. Returns false where the right-hand side is undefined
// (encoder speed ≤ 0).
bool RhsJacobians(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in, double theta_e,
                  const double* y, double* dfdy_rowmajor, double* dfdp_rowmajor);

}  // namespace flywheel
