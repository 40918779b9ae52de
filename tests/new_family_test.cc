// Adding an effect family is one file plus one catalogue line (README, "Layout"): the
// worked example is model/extensions/parallel_spring.h, a constant-stiffness spring k_p
// across an element, in the catalogue's `Families` list. Here it is built from code
// (no JSON), the catalogue lists it, and a fit (estimator/fit.h, the same API the CLI
// uses) frees it: noise-free speeds simulated with k_p = 2600 N m/rad across the
// torsional damper (20 % of the damper's 13000 N m/rad) are fitted from k_p = 0, its
// null, and the estimate recovers the truth to 1e-4 (as the other noise-free recoveries
// in fit_test.cc, whose periodic tolerance 1e-5 rad/s sets that level).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "estimator/fit.h"
#include "estimator/fit_config.h"
#include "io/dataset.h"
#include "model/extensions/catalogue.h"
#include "tests/test_utilities.h"

namespace flywheel {
namespace {

using flywheel_test::Src;

TEST(NewFamily, ParallelSpringIsCataloguedBuiltFromCodeAndFitted) {
  const FamilyInfo* info = FindFamily("parallel_spring");
  ASSERT_NE(info, nullptr) << "the catalogue lists the family";
  EXPECT_EQ(info->applies_to, "any element");
  EXPECT_TRUE(info->differentiable_at_null);

  FitSpec S;
  S.name = "parallel_spring";
  S.engine = LoadEngineConfig(Src("configs/d12_simple.json"));
  EngineModel& m = S.engine.model;
  const int damper = [&] {
    for (size_t e = 0; e < m.elements.size(); ++e)
      if (m.elements[e].name == "damper") return static_cast<int>(e);
    return -1;
  }();
  ASSERT_GE(damper, 0);
  EXPECT_FALSE(info->present(m));
  const int kp = AddParallelSpring(&m, ParallelSpringSpec{damper, 0.0});
  EXPECT_TRUE(info->present(m));
  S.engine.params = m.registry.Defaults();
  EXPECT_EQ(m.registry.info(kp).name, "element.damper.parallel_stiffness");
  EXPECT_EQ(S.engine.params[kp], 0.0);
  const double k_damper = S.engine.params[m.elements[damper].stiffness];
  EXPECT_EQ(k_damper, 13000.0);

  S.solver.pss_tol_speed = 1e-5;
  S.solver.pss_tol_angle = 1e-8;
  S.progress = false;
  S.threads = 2;
  const std::string file = Src("datasets/d12_testbed/points/1500rpm_100pct.json");
  const PointDataset d = ReadPoint(file);
  FitPoint fp;
  fp.name = d.name;
  fp.file = file;
  fp.op = OperatingPointFromDataset(d, 6);
  for (const SpeedSamples& x : SamplesFromPoint(d))
    if (x.instrument != "rotec") fp.signals.push_back(x);  // the simple model has no disc
  ASSERT_FALSE(fp.signals.empty());
  S.points.push_back(fp);
  S.params.push_back(FreeParameterFor(S.engine, kp));
  EXPECT_EQ(S.params[0].param, Parametrisation::kLinear);

  std::vector<double> truth = S.engine.params;
  truth[kp] = 0.2 * k_damper;
  std::string err;
  ASSERT_TRUE(SimulateMeasurements(&S, truth, &err)) << err;
  const FitResult r = RunFit(S);
  ASSERT_TRUE(r.ran) << r.message;
  EXPECT_TRUE(r.converged) << r.termination << " " << r.message;
  ASSERT_EQ(r.estimates.size(), 1u);
  std::printf("parallel_stiffness: truth %.6g, start 0, estimate %.8g\n", truth[kp], r.estimates[0].value);
  EXPECT_NEAR(r.estimates[0].value / truth[kp], 1.0, 1e-4);
}

}  // namespace
}  // namespace flywheel
