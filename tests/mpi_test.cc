// flywheel batch and fit --distributed under mpirun --oversubscribe -n 3 (issue 14).
// Built without MPI these tests are skipped (the build says so); `make deps` installs Open
// MPI, so the default build runs them. As root, Open MPI wants OMPI_ALLOW_RUN_AS_ROOT(_CONFIRM).
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <thread>

#include "tests/test_utilities.h"

namespace {

namespace fs = std::filesystem;
using flywheel_test::Q;
using flywheel_test::ReadText;
using flywheel_test::Src;
using nlohmann::json;

#ifdef FLYWHEEL_MPIEXEC
constexpr const char* kMpiexec = FLYWHEEL_MPIEXEC;
#else
constexpr const char* kMpiexec = "";
#endif

#define REQUIRE_MPI() \
  if (std::string(kMpiexec).empty()) GTEST_SKIP() << "built without MPI (find_package(MPI) found none)"

struct TempDir {
  fs::path path;
  explicit TempDir(const std::string& tag) {
    path = fs::temp_directory_path() / ("flywheel_mpi_" + tag + "_" + std::to_string(::getpid()));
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

// The environment Open MPI needs here: as root its explicit consent; shared memory without
// the single-copy mechanism (containers often forbid the ptrace it needs).
std::string MpiEnv() {
  std::string e = "OMPI_MCA_btl_vader_single_copy_mechanism=none OMPI_MCA_rmaps_base_oversubscribe=1 ";
  if (::geteuid() == 0) e += "OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 ";
  return e;
}

// exec: the shell becomes mpirun (so the test waits for mpirun itself).
std::string Mpirun(int n, const std::string& extra = "", bool exec = false) {
  return MpiEnv() + (exec ? "exec " : "") + Q(kMpiexec) + " --oversubscribe " + extra + " -n " + std::to_string(n) +
         " " + Q(FLYWHEEL_CLI);
}

struct ShellResult {
  int code = -1;
  std::string out, err;
};
ShellResult Shell(const std::string& cmd, const fs::path& dir) {
  const std::string of = (dir / "sh.out").string(), ef = (dir / "sh.err").string();
  const int st = std::system(("cd " + Q(FLYWHEEL_SOURCE_DIR) + " && " + cmd + " >" + Q(of) + " 2>" + Q(ef)).c_str());
  return {WIFEXITED(st) ? WEXITSTATUS(st) : -1, ReadText(of), ReadText(ef)};
}

json Job(const std::string& name, const std::string& command, const std::string& config,
         json options = json::object()) {
  return {{"name", name}, {"command", command}, {"config", config}, {"options", options}};
}
json With(json j, const json& patch) {
  j.merge_patch(patch);
  return j;
}

TEST(MpiBatch, SixJobsOneFailingOnThreeRanks) {
  REQUIRE_MPI();
  TempDir t("six");
  json jobs = json::array();
  jobs.push_back(With(Job("sim_{step}", "simulate", Src("configs/d12_simple.json"), {{"step-deg", "{step}"}}),
                      {{"grid", {{"step", {30, 45, 60}}}}}));
  jobs.push_back(Job("fit_small", "fit", Src("tests/data/fit_small_truth.json"), {{"quiet", true}, {"threads", 1}}));
  jobs.push_back(Job("impossible", "fit", Src("tests/data/fit_small_impossible.json"), {{"quiet", true}}));
  jobs.push_back(
      Job("sens", "sensitivity", Src("configs/d12_simple.json"),
          {{"params", "mass.flywheel.inertia,element.shaft_6_fw.stiffness"}, {"max-order", 3}, {"threads", 1}}));
  const std::string f = t.Write("six.json", {{"format", "flywheel-batch/1"}, {"name", "six"}, {"jobs", jobs}});
  const std::string out = (t.path / "out").string();
  const ShellResult r = Shell(Mpirun(3) + " batch " + Q(f) + " --out " + Q(out), t.path);
  EXPECT_EQ(r.code, 1) << r.err;
  const json rec = json::parse(ReadText(out + "/batch.json"));
  EXPECT_EQ(rec["status"], "finished");
  EXPECT_EQ(rec["exit_code"], 1);
  EXPECT_EQ(rec["mpi"]["ranks"], 3);
  ASSERT_EQ(rec["jobs"].size(), 6u);
  std::set<int> ranks;
  for (const auto& j : rec["jobs"]) {
    const std::string name = j["name"];
    ASSERT_FALSE(j["rank"].is_null()) << name;
    ranks.insert(j["rank"].get<int>());
    EXPECT_GT(j["wall_s"].get<double>(), 0.0) << name;
    if (name == "impossible") {
      EXPECT_EQ(j["status"], "failed");
      EXPECT_EQ(j["exit_code"], 3);
      EXPECT_NE(ReadText(j["stderr"]).find("the fit could not run"), std::string::npos);
      EXPECT_FALSE(fs::exists(out + "/impossible/fit.json"));
      continue;
    }
    EXPECT_EQ(j["status"], "ok") << name << ": " << ReadText(j["stderr"]);
    EXPECT_EQ(j["exit_code"], 0) << name;
  }
  for (const char* s : {"30", "45", "60"}) {
    EXPECT_TRUE(fs::is_regular_file(out + "/sim_" + s + "/simulation.json")) << s;
    EXPECT_TRUE(fs::is_regular_file(out + "/sim_" + s + "/simulation.csv")) << s;
  }
  for (const char* file : {"fit.json", "fit_parameters.csv", "fit_points.csv", "fit_traces.csv"})
    EXPECT_TRUE(fs::is_regular_file(out + "/fit_small/" + file)) << file;
  EXPECT_TRUE(fs::is_regular_file(out + "/sens/sensitivity.json"));
  EXPECT_TRUE(fs::is_regular_file(out + "/sens/sensitivity_orders.csv"));
  EXPECT_GE(ranks.size(), 2u) << "the jobs are shared between ranks";
  // The same outputs as the command alone.
  const std::string alone = (t.path / "alone").string();
  const ShellResult a = Shell(
      Q(FLYWHEEL_CLI) + " simulate " + Q(Src("configs/d12_simple.json")) + " --step-deg 45 --out " + Q(alone), t.path);
  ASSERT_EQ(a.code, 0) << a.err;
  EXPECT_EQ(ReadText(alone + ".csv"), ReadText(out + "/sim_45/simulation.csv"));
  EXPECT_EQ(ReadText(alone + ".json"), ReadText(out + "/sim_45/simulation.json"));
}

// One fitted and one held-out point, two instruments each: four blocks over three ranks
// (rank 0 holds a fitted and a held-out block).
json FourBlockFit() {
  return {{"format", "flywheel-fit/1"},
          {"name", "four_blocks"},
          {"engine", Src("configs/d12_simple.json")},
          {"data",
           {{"campaign", Src("datasets/d12_simple_truth/campaign.json")},
            {"points", {"1500rpm_100pct"}},
            {"holdout", {"1900rpm_100pct"}}}},
          {"instruments", {"s6", "rotec"}},
          {"pressure_uncertainty", "off"},
          {"parameters",
           {{{"name", "mass.flywheel.inertia"}, {"initial_factor", 0.95}},
            {{"name", "element.shaft_6_fw.stiffness"}, {"initial_factor", 1.05}},
            {{"name", "pressure.shift"}}}},
          {"options", {{"threads", 1}, {"max_iterations", 3}}}};
}

json WithoutTimes(json j) {
  j.erase("wall_seconds");
  return j;
}

TEST(MpiFit, DistributedFitIsBitIdenticalToTheSerialFit) {
  REQUIRE_MPI();
  TempDir t("fit");
  const std::string f = t.Write("four.json", FourBlockFit());
  const std::string serial = (t.path / "serial").string(), dist = (t.path / "dist").string();
  const ShellResult a = Shell(Q(FLYWHEEL_CLI) + " fit " + Q(f) + " --quiet --out " + Q(serial), t.path);
  ASSERT_EQ(a.code, 0) << a.err;
  const ShellResult b = Shell(Mpirun(3) + " fit " + Q(f) + " --distributed --out " + Q(dist), t.path);
  ASSERT_EQ(b.code, 0) << b.err;
  EXPECT_NE(b.err.find("fit --distributed: 3 ranks, 4 blocks"), std::string::npos) << b.err;
  const json ja = json::parse(ReadText(serial + "/fit.json")), jb = json::parse(ReadText(dist + "/fit.json"));
  ASSERT_TRUE(ja.contains("wall_seconds")) << "the one field allowed to differ";
  // Every number of fit.json, estimates, covariance, per-block traces, equal to the last bit
  // (nlohmann writes doubles so that they read back exactly).
  EXPECT_EQ(WithoutTimes(ja), WithoutTimes(jb));
  for (const char* file : {"fit_parameters.csv", "fit_points.csv", "fit_traces.csv"})
    EXPECT_EQ(ReadText(serial + "/" + file), ReadText(dist + "/" + file)) << file;
  // The same printed summary on rank 0 (its first line ends with the wall time), and
  // nothing printed by the workers.
  const auto body = [](const std::string& s) { return s.substr(std::min(s.size(), s.find('\n'))); };
  EXPECT_EQ(body(a.out), body(b.out));
  EXPECT_GT(body(a.out).size(), 200u);
}

// Waits for the batch record to show a job running on a rank other than 0; returns that
// rank's pid (0 on timeout).
int BusyWorkerPid(const std::string& record, double seconds) {
  const auto t0 = std::chrono::steady_clock::now();
  while (std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() < seconds) {
    try {
      const json j = json::parse(ReadText(record));
      for (const auto& r : j["ranks"])
        if (r["rank"].get<int>() > 0 && r["state"] == "busy" && r["pid"].get<int>() > 0) return r["pid"].get<int>();
    } catch (const std::exception&) {
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return 0;
}

json KillBatch() {
  json jobs = json::array();
  jobs.push_back(With(Job("fit_{k}", "fit", Src("configs/fits/d12_simple_truth.json"),
                          {{"quiet", true}, {"threads", 1}, {"max-iterations", 3}}),
                      {{"grid", {{"k", {1, 2, 3}}}}}));
  return {{"format", "flywheel-batch/1"}, {"name", "kill"}, {"rank_timeout_s", 3}, {"jobs", jobs}};
}

// Under mpirun --enable-recovery the other ranks live on: the dead rank's job runs again.
TEST(MpiBatch, KilledWorkerRankItsJobRunsAgain) {
  REQUIRE_MPI();
  TempDir t("kill");
  const std::string f = t.Write("kill.json", KillBatch());
  const std::string out = (t.path / "out").string();
  const std::string cmd = "cd " + Q(FLYWHEEL_SOURCE_DIR) + " && " + Mpirun(3, "--enable-recovery", true) + " batch " +
                          Q(f) + " --out " + Q(out) + " >" + Q((t.path / "o").string()) + " 2>" +
                          Q((t.path / "e").string());
  const pid_t launcher = fork();
  if (launcher == 0) {
    execl("/bin/sh", "sh", "-c", cmd.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  const int victim = BusyWorkerPid(out + "/batch.json", 60);
  ASSERT_GT(victim, 0) << ReadText((t.path / "e").string());
  ASSERT_EQ(::kill(victim, SIGKILL), 0);
  int st = 0;
  waitpid(launcher, &st, 0);
  const json rec = json::parse(ReadText(out + "/batch.json"));
  EXPECT_EQ(rec["status"], "finished") << ReadText((t.path / "e").string());
  EXPECT_EQ(rec["exit_code"], 0);
  int lost_ranks = 0;
  for (const auto& r : rec["ranks"])
    if (r["state"] == "lost") {
      ++lost_ranks;
      EXPECT_EQ(r["pid"], victim);
    }
  EXPECT_EQ(lost_ranks, 1);
  int rerun = 0;
  ASSERT_EQ(rec["jobs"].size(), 3u);
  for (const auto& j : rec["jobs"]) {
    EXPECT_EQ(j["status"], "ok") << j.dump();
    EXPECT_TRUE(fs::is_regular_file(out + "/" + j["name"].get<std::string>() + "/fit.json")) << j["name"];
    if (j["runs"].size() == 2) {
      ++rerun;
      EXPECT_EQ(j["runs"][0]["status"], "lost");
      EXPECT_EQ(j["runs"][1]["status"], "ok");
      EXPECT_NE(j["runs"][1]["rank"], j["runs"][0]["rank"]);
    }
  }
  EXPECT_EQ(rerun, 1) << "the killed rank's job ran again";
}

// Under a plain mpirun the launcher ends every rank; the record says what was lost and
// what was not run, and every job is in it.
TEST(MpiBatch, KilledWorkerRankUnderPlainMpirunJobsReportedLost) {
  REQUIRE_MPI();
  TempDir t("kill_plain");
  const std::string f = t.Write("kill.json", KillBatch());
  const std::string out = (t.path / "out").string();
  const std::string cmd = "cd " + Q(FLYWHEEL_SOURCE_DIR) + " && " + Mpirun(3, "", true) + " batch " + Q(f) + " --out " +
                          Q(out) + " >" + Q((t.path / "o").string()) + " 2>" + Q((t.path / "e").string());
  const pid_t launcher = fork();
  if (launcher == 0) {
    execl("/bin/sh", "sh", "-c", cmd.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  const int victim = BusyWorkerPid(out + "/batch.json", 60);
  ASSERT_GT(victim, 0) << ReadText((t.path / "e").string());
  ASSERT_EQ(::kill(victim, SIGKILL), 0);
  int st = 0;
  waitpid(launcher, &st, 0);
  EXPECT_NE(WEXITSTATUS(st), 0);
  const json rec = json::parse(ReadText(out + "/batch.json"));
  // Open MPI 4.1's launcher usually sends rank 0 SIGTERM (caught: the record is closed as
  // "interrupted"), but was also seen to send SIGCONT then SIGKILL, which no process can
  // catch: the record then stays as last written ("running"), and must still be true.
  const bool closed = rec["status"] == "interrupted";
  int victim_rank = -1;
  for (const auto& r : rec["ranks"])
    if (r["pid"] == victim) victim_rank = r["rank"];
  ASSERT_GT(victim_rank, 0) << rec.dump();
  EXPECT_TRUE(closed || rec["status"] == "running") << rec.dump();
  if (closed) EXPECT_EQ(rec["exit_code"], 1);
  ASSERT_EQ(rec["jobs"].size(), 3u);
  int lost = 0;
  for (const auto& j : rec["jobs"]) {
    const std::string s = j["status"];
    if (closed) {
      EXPECT_TRUE(s == "ok" || s == "lost" || s == "not_run") << j.dump();
      if (s != "ok") EXPECT_FALSE(j["note"].get<std::string>().empty());
    } else {
      EXPECT_TRUE(s == "ok" || s == "running" || s == "pending") << j.dump();
    }
    // Whatever the record says is ok finished: its output is there.
    if (s == "ok")
      EXPECT_TRUE(fs::is_regular_file(out + "/" + j["name"].get<std::string>() + "/fit.json")) << j["name"];
    // The killed rank's job is never reported ok.
    if (j["rank"] == victim_rank) lost += s == (closed ? "lost" : "running");
  }
  EXPECT_EQ(lost, 1) << "the killed rank's job is reported " << (closed ? "lost" : "running");
}

}  // namespace
