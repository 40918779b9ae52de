// The library-level sensitivity run (estimator/sensitivity_spec.h): the request's
// defaults resolved as the README states them, bad requests refused naming what was
// expected, progress through the callback, and the run's numbers equal to the per-point
// computation it wraps.
#include "estimator/sensitivity_spec.h"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "io/errors.h"

namespace flywheel {
namespace {

const std::string kRoot = FLYWHEEL_SOURCE_DIR;

SensitivityRequest TestBed() {
  SensitivityRequest r;
  r.engine_file = kRoot + "/configs/d12_simple.json";
  r.campaign_file = kRoot + "/datasets/d12_testbed/campaign.json";
  return r;
}

TEST(SensitivitySpec, DefaultsAreTheFullLoadPointOfEachSpeedAndThe1900rpmStudyPoint) {
  SensitivityRequest r = TestBed();
  r.perturbation_study = true;
  r.threads = 64;
  const SensitivitySpec S = LoadSensitivitySpec(r);
  std::vector<std::string> names;
  for (const auto& op : S.points) names.push_back(op.name);
  EXPECT_EQ(names, (std::vector<std::string>{"1000rpm_100pct", "1250rpm_100pct", "1500rpm_100pct", "1700rpm_100pct",
                                             "1900rpm_100pct"}));
  for (const auto& op : S.points) EXPECT_EQ(op.balance, Balance::kFriction) << op.name;
  EXPECT_TRUE(S.study);
  EXPECT_EQ(S.study_point.name, "1900rpm_100pct");
  EXPECT_NEAR(S.study_point.mean_speed * 30.0 / M_PI, 1900.0, 1.0);
  EXPECT_EQ(S.threads, 5);  // never more threads than points
  EXPECT_EQ(S.coords.size(), static_cast<size_t>(S.engine.model.registry.size()));
}

TEST(SensitivitySpec, BadRequestsNameWhatWasExpected) {
  SensitivityRequest r = TestBed();
  r.points = {"1500rpm_100pct", "3000rpm_100pct"};
  try {
    LoadSensitivitySpec(r);
    ADD_FAILURE() << "an unknown point was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("3000rpm_100pct"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("1900rpm_50pct"), std::string::npos) << e.what();  // lists what it has
  }
  r = TestBed();
  r.params = {"element.*.nonsense"};
  EXPECT_THROW(LoadSensitivitySpec(r), std::invalid_argument);
  r = TestBed();
  r.max_order = 200;
  EXPECT_THROW(LoadSensitivitySpec(r), std::invalid_argument);
  r = TestBed();
  r.campaign_file.clear();
  r.points = {"1500rpm_100pct"};
  EXPECT_THROW(LoadSensitivitySpec(r), std::invalid_argument);
  r = TestBed();
  r.campaign_file = kRoot + "/configs/d12_simple.json";  // not a campaign
  EXPECT_THROW(LoadSensitivitySpec(r), InputError);
}

TEST(SensitivitySpec, RunReportsProgressAndEqualsThePerPointComputation) {
  SensitivityRequest r = TestBed();
  r.points = {"1500rpm_100pct", "1000rpm_50pct"};
  r.params = {"mass.flywheel.inertia", "element.damper.*"};
  r.max_order = 6;
  r.threads = 2;
  SensitivitySpec S = LoadSensitivitySpec(r);
  ASSERT_EQ(S.points.size(), 2u);
  ASSERT_EQ(S.coords.size(), 3u);  // the damper's stiffness and damping, the flywheel's inertia
  std::vector<std::string> lines;
  S.on_progress = [&](const std::string& l) { lines.push_back(l); };
  testing::internal::CaptureStderr();
  const SensitivityResult R = RunSensitivityAnalysis(S);
  const std::string err = testing::internal::GetCapturedStderr();
  ASSERT_TRUE(R.ok) << R.failed_at << ": " << R.failure.message;
  EXPECT_TRUE(err.empty()) << err;
  ASSERT_EQ(lines.size(), 3u);  // the header and one line per point
  EXPECT_NE(lines[0].find("2 point(s) x 3 parameter(s)"), std::string::npos) << lines[0];
  for (size_t k = 1; k < lines.size(); ++k) EXPECT_NE(lines[k].find(": ok,"), std::string::npos) << lines[k];
  // The same numbers as the per-point computation, point by point.
  for (size_t k = 0; k < S.points.size(); ++k) {
    const PointSensitivity p = ComputePointSensitivity(S.engine, S.points[k], S.solver, S.coords, S.options);
    ASSERT_TRUE(p.status.ok);
    EXPECT_EQ(R.points[k].point, S.points[k].name);
    EXPECT_LE((R.points[k].d_cos_rpm - p.d_cos_rpm).cwiseAbs().maxCoeff(),
              1e-12 * (1 + p.d_cos_rpm.cwiseAbs().maxCoeff()));
    EXPECT_LE((R.points[k].d_sin_rpm - p.d_sin_rpm).cwiseAbs().maxCoeff(),
              1e-12 * (1 + p.d_sin_rpm.cwiseAbs().maxCoeff()));
  }
  EXPECT_EQ(R.identifiability.columns, 3);
  EXPECT_EQ(R.identifiability.rows, 2 * 12 * 2);  // points × orders 0.5..6 × (cos, sin)
  // The summary text names every point and the identifiability table.
  const std::string text = SensitivitySummaryText(S, R, 5);
  for (const auto& op : S.points) EXPECT_NE(text.find("point " + op.name + ":"), std::string::npos);
  EXPECT_NE(text.find("identifiability: stacked Jacobian of 2 point(s) x 12 orders"), std::string::npos) << text;
}

}  // namespace
}  // namespace flywheel
