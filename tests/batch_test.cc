// flywheel batch without MPI (issue 14): the config's checks, the serial run and its record;
// and the fit through a BlockService (the path fit --distributed takes) against the plain
// fit, in one process. The same under mpirun: tests/mpi_test.cc.
#include "parallel/batch.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "estimator/block_server.h"
#include "estimator/fit.h"
#include "estimator/fit_config.h"
#include "tests/test_utilities.h"

namespace {

namespace fs = std::filesystem;
using flywheel_test::Q;
using flywheel_test::ReadText;
using flywheel_test::RunFlywheel;
using flywheel_test::Src;
using nlohmann::json;

struct TempDir {
  fs::path path;
  explicit TempDir(const std::string& tag) {
    path = fs::temp_directory_path() / ("flywheel_batch_" + tag + "_" + std::to_string(::getpid()));
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
  std::string Write(const std::string& name, const json& j) const {
    const std::string p = (path / name).string();
    std::ofstream(p) << j.dump(1);
    return p;
  }
};

json Job(const std::string& name, const std::string& command, const std::string& config,
         json options = json::object()) {
  return {{"name", name}, {"command", command}, {"config", config}, {"options", options}};
}
json With(json j, const json& patch) {
  j.merge_patch(patch);
  return j;
}
json Batch(const json& jobs, const std::string& format = "flywheel-batch/1") {
  return {{"format", format}, {"name", "b"}, {"jobs", jobs}};
}

TEST(BatchConfig, BadInputNamesFileFieldAndExpected) {
  TempDir t("config");
  struct Case {
    json batch;
    std::string key, expected;
  };
  const json good = Job("a", "simulate", Src("configs/d12_simple.json"), {{"step-deg", 30}});
  const std::string d12 = Src("configs/d12_simple.json");
  std::vector<Case> cases;
  cases.push_back({Batch(json::array({good}), "flywheel-batch/2"), "format", "flywheel-batch/1"});
  cases.push_back({Batch(json::array()), "jobs", "non-empty"});
  cases.push_back({Batch(json::array({Job("a", "modal", d12)})), "jobs[0].command", "one of fit, check"});
  cases.push_back({Batch(json::array({Job("a/b", "simulate", d12)})), "jobs[0].name", "job name"});
  cases.push_back({Batch(json::array({good, good})), "jobs[1].name", "no other job"});
  cases.push_back({Batch(json::array({Job("a", "simulate", "no_such.json")})), "jobs[0].config", "existing config"});
  cases.push_back(
      {Batch(json::array({Job("a", "simulate", d12, {{"out", "x"}})})), "jobs[0].options.out", "other than --out"});
  cases.push_back({Batch(json::array({Job("a_{seed}", "simulate", d12)})), "jobs[0].name", "placeholders"});
  cases.push_back({Batch(json::array({With(good, {{"after", {"nobody"}}}), Job("c", "simulate", d12)})),
                   "jobs[0].after", "names of jobs"});
  cases.push_back(
      {Batch(json::array({With(good, {{"after", {"c"}}}), With(Job("c", "simulate", d12), {{"after", {"a"}}})})),
       "jobs[0].name", "no cycle"});
  cases.push_back({Batch(json::array({With(good, {{"colour", "red"}})})), "colour", ""});
  cases.push_back(
      {Batch(json::array({With(good, {{"grid", {{"k", json::array()}}}})})), "jobs[0].grid.k", "non-empty array"});

  for (size_t i = 0; i < cases.size(); ++i) {
    const std::string f = t.Write("bad" + std::to_string(i) + ".json", cases[i].batch);
    const std::string out = (t.path / ("out" + std::to_string(i))).string();
    const auto r = RunFlywheel("batch " + Q(f) + " --out " + Q(out) + " --quiet");
    EXPECT_EQ(r.code, 2) << i << ": " << r.err;
    EXPECT_NE(r.err.find(f), std::string::npos) << i << ": " << r.err;
    EXPECT_NE(r.err.find(cases[i].key), std::string::npos) << i << ": " << r.err;
    EXPECT_NE(r.err.find(cases[i].expected), std::string::npos) << i << ": " << r.err;
    EXPECT_FALSE(fs::exists(out)) << i << ": nothing may be written";
  }
}

TEST(BatchConfig, OutputFolderMustBeNewEmptyOrAnEarlierBatchWithForce) {
  TempDir t("outdir");
  const std::string f = t.Write(
      "b.json", Batch(json::array({Job("sim", "simulate", Src("configs/d12_simple.json"), {{"step-deg", 60}})})));
  fs::create_directories(t.path / "foreign");
  std::ofstream(t.path / "foreign" / "notes.txt") << "mine";
  auto r = RunFlywheel("batch " + Q(f) + " --out " + Q((t.path / "foreign").string()) + " --quiet");
  EXPECT_EQ(r.code, 2) << r.err;
  EXPECT_NE(r.err.find("--out"), std::string::npos) << r.err;
  EXPECT_EQ(ReadText((t.path / "foreign" / "notes.txt").string()), "mine");
  const std::string out = (t.path / "run").string();
  r = RunFlywheel("batch " + Q(f) + " --out " + Q(out) + " --quiet");
  ASSERT_EQ(r.code, 0) << r.err;
  r = RunFlywheel("batch " + Q(f) + " --out " + Q(out) + " --quiet");
  EXPECT_EQ(r.code, 2) << "an earlier batch's folder needs --force: " << r.err;
  r = RunFlywheel("batch " + Q(f) + " --out " + Q(out) + " --quiet --force");
  EXPECT_EQ(r.code, 0) << r.err;
}

// Serially (no launcher): a grid, a dependency, a failing job and the one that waits for it.
TEST(Batch, SerialRunRecordsEveryJobAndGoesOnAfterAFailure) {
  TempDir t("serial");
  json jobs = json::array();
  jobs.push_back(With(Job("sim_{step}", "simulate", Src("configs/d12_simple.json"), {{"step-deg", "{step}"}}),
                      {{"grid", {{"step", {30, 60}}}}, {"expected_s", 1}}));
  jobs.push_back(Job("bad_fit", "fit", Src("tests/data/fit_small_impossible.json"), {{"quiet", true}}));
  jobs.push_back(
      With(Job("after_bad", "simulate", Src("configs/d12_simple.json"), {{"step-deg", 60}}), {{"after", {"bad_fit"}}}));
  jobs.push_back(
      With(Job("after_sim", "simulate", Src("configs/d12_simple.json"), {{"step-deg", 90}}), {{"after", {"sim_30"}}}));
  const std::string f = t.Write("b.json", Batch(jobs));
  const std::string out = (t.path / "out").string();
  const auto r = RunFlywheel("batch " + Q(f) + " --out " + Q(out));
  EXPECT_EQ(r.code, 1) << r.err;
  const json rec = json::parse(ReadText(out + "/batch.json"));
  EXPECT_EQ(rec["format"], "flywheel-batch-result/1");
  EXPECT_EQ(rec["status"], "finished");
  EXPECT_EQ(rec["exit_code"], 1);
  EXPECT_EQ(rec["mpi"]["ranks"], 1);
  ASSERT_EQ(rec["jobs"].size(), 5u);
  std::map<std::string, json> by;
  for (const auto& j : rec["jobs"]) by[j["name"]] = j;
  for (const char* n : {"sim_30", "sim_60", "after_sim"}) {
    EXPECT_EQ(by[n]["status"], "ok") << n;
    EXPECT_EQ(by[n]["exit_code"], 0) << n;
    EXPECT_EQ(by[n]["rank"], 0) << n;
    EXPECT_GT(by[n]["wall_s"].get<double>(), 0.0) << n;
    EXPECT_TRUE(fs::is_regular_file(out + "/" + n + "/simulation.json")) << n;
    EXPECT_TRUE(fs::is_regular_file(out + "/" + n + "/simulation.csv")) << n;
  }
  EXPECT_EQ(by["bad_fit"]["status"], "failed");
  EXPECT_EQ(by["bad_fit"]["exit_code"], 3);
  EXPECT_NE(ReadText(by["bad_fit"]["stderr"]).find("the fit could not run"), std::string::npos);
  EXPECT_EQ(by["after_bad"]["status"], "skipped");
  EXPECT_NE(by["after_bad"]["note"].get<std::string>().find("bad_fit"), std::string::npos);
  EXPECT_FALSE(fs::exists(out + "/after_bad"));
  // The job's outputs are the single command's, byte for byte.
  const std::string alone = (t.path / "alone").string();
  // (The batch passes the config by its absolute path, which the outputs quote.)
  const auto a = RunFlywheel("simulate " + Q(Src("configs/d12_simple.json")) + " --step-deg 60 --out " + Q(alone));
  ASSERT_EQ(a.code, 0) << a.err;
  EXPECT_EQ(ReadText(alone + ".csv"), ReadText(out + "/sim_60/simulation.csv"));
  EXPECT_EQ(ReadText(alone + ".json"), ReadText(out + "/sim_60/simulation.json"));
  EXPECT_EQ(ReadText(by["sim_60"]["stdout"]), a.out);
}

TEST(Batch, JobTimeoutIsRecorded) {
  TempDir t("timeout");
  const std::string f =
      t.Write("b.json",
              Batch(json::array({With(Job("slow", "fit", Src("configs/fits/d12_simple_truth.json"), {{"quiet", true}}),
                                      {{"timeout_s", 0.3}})})));
  const std::string out = (t.path / "out").string();
  const auto r = RunFlywheel("batch " + Q(f) + " --out " + Q(out) + " --quiet");
  EXPECT_EQ(r.code, 1) << r.err;
  const json rec = json::parse(ReadText(out + "/batch.json"));
  EXPECT_EQ(rec["jobs"][0]["status"], "timeout");
  EXPECT_EQ(rec["jobs"][0]["signal"], 9);
  EXPECT_FALSE(fs::exists(out + "/slow/fit.json"));
}

// The fit through a BlockService (every evaluation by the callback, outcomes handed to the
// cost functions) equals the plain fit bit for bit: the path of fit --distributed, here
// with all blocks in this process.
TEST(DistributedFit, BlockServicePathIsBitIdenticalToTheFit) {
  flywheel::FitSpec spec = flywheel::LoadFitSpec(Src("tests/data/fit_small_truth.json"));
  spec.progress = false;
  spec.threads = 1;
  spec.max_iterations = 6;
  const flywheel::FitResult a = flywheel::RunFit(spec);
  flywheel::FitSpec spec2 = spec;
  spec2.block_service = std::make_shared<flywheel::LocalBlockService>(spec2, 1);
  const flywheel::FitResult b = flywheel::RunFit(spec2);
  ASSERT_TRUE(a.ran && b.ran);
  EXPECT_EQ(a.iterations, b.iterations);
  EXPECT_EQ(a.final_cost, b.final_cost);
  EXPECT_EQ(a.x, b.x);
  EXPECT_EQ(a.cycle_equivalents, b.cycle_equivalents);
  EXPECT_EQ(a.jacobian_solves, b.jacobian_solves);
  EXPECT_EQ(a.residual_solves, b.residual_solves);
  EXPECT_TRUE(a.covariance_x == b.covariance_x);
  ASSERT_EQ(a.blocks.size(), b.blocks.size());
  for (size_t i = 0; i < a.blocks.size(); ++i) {
    EXPECT_EQ(a.blocks[i].chi2, b.blocks[i].chi2) << i;
    EXPECT_EQ(a.blocks[i].simulated_rpm, b.blocks[i].simulated_rpm) << i;
    EXPECT_EQ(a.blocks[i].friction_scale, b.blocks[i].friction_scale) << i;
  }
}

}  // namespace

namespace {

// The README's example: a seed study of the bundled truth campaign, synth then fit per seed.
TEST(BatchConfig, SeedStudyExampleExpandsToSynthAndFitPerSeed) {
  const std::string dir = "/tmp/seeds_out";
  const flywheel::BatchSpec S = flywheel::LoadBatchSpec(Src("configs/batch/d12_simple_truth_seeds.json"), dir);
  ASSERT_EQ(S.jobs.size(), 16u);
  for (int k = 1; k <= 8; ++k) {
    const flywheel::BatchJob& syn = S.jobs[k - 1];
    const flywheel::BatchJob& fit = S.jobs[7 + k];
    EXPECT_EQ(syn.name, "truth_s" + std::to_string(k));
    EXPECT_EQ(syn.command, "synth");
    EXPECT_EQ(fs::path(syn.config), fs::path(Src("configs/synth/d12_simple_truth.json")).lexically_normal());
    EXPECT_NE(std::find(syn.options.begin(), syn.options.end(), std::to_string(k)), syn.options.end());
    EXPECT_EQ(fit.name, "fit_s" + std::to_string(k));
    EXPECT_EQ(fit.after, std::vector<std::string>{syn.name});
    EXPECT_NE(
        std::find(fit.options.begin(), fit.options.end(), dir + "/truth_s" + std::to_string(k) + "/campaign.json"),
        fit.options.end());
    EXPECT_GT(fit.expected_s, syn.expected_s);
  }
}

}  // namespace
