#include "parallel/batch.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <csignal>
#include <ctime>
#include <filesystem>
#include <functional>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <thread>

#include "io/config.h"
#include "io/errors.h"
#include "io/json_reader.h"
#include "io/paths.h"

namespace flywheel {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const std::vector<std::string> kCommands = {"fit", "check", "sensitivity", "diagnose", "simulate", "synth"};
// Expected seconds when a job does not say (only the order of the queue depends on it).
double DefaultExpected(const std::string& c) {
  if (c == "diagnose") return 300;
  if (c == "fit" || c == "check") return 60;
  if (c == "sensitivity") return 30;
  if (c == "synth") return 20;
  return 5;
}
// Options whose value is a file: relative ones resolve against the batch file's folder.
const std::set<std::string> kPathOptions = {"campaign", "op", "solver"};
// Options the batch sets itself.
const std::set<std::string> kManagedOptions = {"out", "force", "help", "junit", "export-model"};

bool IsIdentifier(const std::string& s) {
  if (s.empty()) return false;
  for (char c : s)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_')) return false;
  return true;
}

// Replaces {key} by vars[key]; an unknown {identifier} is an error.
std::string Substitute(const std::string& s, const std::map<std::string, std::string>& vars, const JsonNode& node,
                       const std::string& key) {
  std::string out;
  for (size_t i = 0; i < s.size();) {
    if (s[i] == '{') {
      const size_t e = s.find('}', i);
      if (e != std::string::npos && IsIdentifier(s.substr(i + 1, e - i - 1))) {
        const std::string v = s.substr(i + 1, e - i - 1);
        const auto it = vars.find(v);
        if (it == vars.end()) {
          std::string known = "{dir}";
          for (const auto& [k, _] : vars)
            if (k != "dir") known += ", {" + k + "}";
          node.Fail(key, "placeholders among " + known, "\"{" + v + "}\" in \"" + s + "\"");
        }
        out += it->second;
        i = e + 1;
        continue;
      }
    }
    out += s[i++];
  }
  return out;
}

std::string ScalarText(const json& v) {
  if (v.is_string()) return v.get<std::string>();
  if (v.is_number_integer() || v.is_number_unsigned()) return v.dump();
  if (v.is_number_float()) {
    const double d = v.get<double>();
    if (d == std::floor(d) && std::abs(d) < 1e15) return std::to_string(static_cast<long long>(d));
    return v.dump();
  }
  return v.dump();
}

std::string Resolve(const std::string& batch_file, const std::string& p) {
  if (p.empty() || fs::path(p).is_absolute()) return p;
  return fs::absolute(ResolvePath(batch_file, p)).lexically_normal().string();
}

void CheckName(const JsonNode& node, const std::string& name) {
  bool ok = !name.empty() && name.size() <= 64 && name[0] != '-' && name != "logs";
  for (char c : name) ok = ok && (std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-');
  if (!ok)
    node.Fail("name",
              "a job name of 1-64 characters A-Z a-z 0-9 _ - (not starting with '-', not \"logs\"): it names the job's "
              "folder",
              "\"" + name + "\"");
}

}  // namespace

BatchSpec LoadBatchSpec(const std::string& file, const std::string& out_dir) {
  const json root_j = ReadJsonFile(file);
  const JsonNode root(root_j, file, "");
  root.ExpectObject({"format", "name", "description", "note", "jobs", "rank_timeout_s", "lost_retries"});
  if (root.String("format") != "flywheel-batch/1")
    root.Fail("format", "\"flywheel-batch/1\"", "\"" + root.String("format") + "\"");
  BatchSpec S;
  S.file = file;
  S.name = root.String("name");
  S.description = root.String("description", "");
  S.rank_timeout_s = root.Number("rank_timeout_s", 60.0);
  if (!(S.rank_timeout_s >= 1.0 && S.rank_timeout_s <= 86400.0))
    root.Fail("rank_timeout_s", "a number of seconds in [1, 86400]", std::to_string(S.rank_timeout_s));
  S.lost_retries = root.Integer("lost_retries", 1);
  if (S.lost_retries < 0 || S.lost_retries > 10)
    root.Fail("lost_retries", "an integer in [0, 10]", std::to_string(S.lost_retries));
  const JsonNode jobs = root.Child("jobs");
  if (jobs.ArraySize() == 0) root.Fail("jobs", "a non-empty array of jobs", "an empty array");
  std::map<std::string, std::string> where;  // job name → key path that made it
  for (size_t i = 0; i < jobs.ArraySize(); ++i) {
    const JsonNode jn = jobs.At(i);
    jn.ExpectObject({"name", "command", "config", "options", "grid", "after", "expected_s", "timeout_s", "note"});
    const std::string command = jn.String("command");
    if (std::find(kCommands.begin(), kCommands.end(), command) == kCommands.end())
      jn.Fail("command", "one of fit, check, sensitivity, diagnose, simulate, synth", "\"" + command + "\"");
    // The grid: every combination of its values (keys in alphabetical order, the last fastest).
    std::vector<std::map<std::string, std::string>> combos{{{"dir", out_dir}}};
    if (jn.Has("grid")) {
      const JsonNode g = jn.Child("grid");
      if (!g.json().is_object() || g.json().empty())
        jn.Fail("grid", "an object of placeholder name → non-empty array of values", Describe(g.json()));
      for (const auto& [k, vals] : g.json().items()) {
        if (!IsIdentifier(k) || k == "dir")
          g.Fail(k, "a placeholder name of letters, digits and _ (not \"dir\")", "\"" + k + "\"");
        if (!vals.is_array() || vals.empty()) g.Fail(k, "a non-empty array of strings or numbers", Describe(vals));
        std::vector<std::map<std::string, std::string>> next;
        for (const auto& c : combos)
          for (size_t v = 0; v < vals.size(); ++v) {
            if (!vals[v].is_string() && !vals[v].is_number())
              g.Fail(k + "[" + std::to_string(v) + "]", "a string or a number", Describe(vals[v]));
            auto c2 = c;
            c2[k] = ScalarText(vals[v]);
            next.push_back(c2);
          }
        combos = next;
      }
      if (combos.size() > 100000) jn.Fail("grid", "at most 100000 combinations", std::to_string(combos.size()));
    }
    const double expected = jn.Number("expected_s", DefaultExpected(command));
    if (!(expected > 0)) jn.Fail("expected_s", "a positive number of seconds", std::to_string(expected));
    const double timeout = jn.Number("timeout_s", 0.0);
    if (!(timeout >= 0)) jn.Fail("timeout_s", "a non-negative number of seconds (0: none)", std::to_string(timeout));
    for (const auto& vars : combos) {
      BatchJob J;
      J.command = command;
      J.expected_s = expected;
      J.timeout_s = timeout;
      J.name = Substitute(jn.String("name"), vars, jn, "name");
      CheckName(jn, J.name);
      if (where.count(J.name))
        jn.Fail("name", "a name no other job has (after the grid's placeholders)",
                "\"" + J.name + "\", also made by " + where[J.name]);
      where[J.name] = jn.KeyPath("name");
      J.config = Resolve(file, Substitute(jn.String("config"), vars, jn, "config"));
      if (J.config.find(out_dir) != 0 && !fs::is_regular_file(J.config))
        jn.Fail("config", "an existing config file (relative paths resolve against the batch file's folder)",
                "\"" + J.config + "\"");
      if (jn.Has("options")) {
        const JsonNode on = jn.Child("options");
        if (!on.json().is_object())
          jn.Fail("options", "an object of command-line options (name without --: value)", Describe(on.json()));
        for (const auto& [k, v] : on.json().items()) {
          if (kManagedOptions.count(k))
            on.Fail(
                k,
                "an option other than --out, --force, --help, --junit, --export-model (the batch places the outputs)",
                "\"" + k + "\"");
          if (k.empty() || k[0] == '-') on.Fail(k, "an option name without the leading --", "\"" + k + "\"");
          std::vector<json> vals;
          if (v.is_array())
            vals.assign(v.begin(), v.end());
          else
            vals.push_back(v);
          for (const json& e : vals) {
            if (e.is_boolean()) {
              if (e.get<bool>()) J.options.push_back("--" + k);
              continue;
            }
            if (!e.is_string() && !e.is_number())
              on.Fail(k, "a string, a number, true/false, or an array of strings and numbers", Describe(e));
            std::string s = Substitute(ScalarText(e), vars, on, k);
            if (kPathOptions.count(k)) s = Resolve(file, s);
            J.options.push_back("--" + k);
            J.options.push_back(s);
          }
        }
      }
      if (jn.Has("after")) {
        const JsonNode an = jn.Child("after");
        for (size_t a = 0; a < an.ArraySize(); ++a) {
          if (!an.json()[a].is_string()) an.Fail("[" + std::to_string(a) + "]", "a job name", Describe(an.json()[a]));
          J.after.push_back(Substitute(an.json()[a].get<std::string>(), vars, jn, "after"));
        }
      }
      S.jobs.push_back(J);
    }
  }
  // Dependencies: known jobs, no cycle.
  std::map<std::string, int> index;
  for (size_t i = 0; i < S.jobs.size(); ++i) index[S.jobs[i].name] = static_cast<int>(i);
  for (const BatchJob& J : S.jobs)
    for (const std::string& d : J.after) {
      if (!index.count(d))
        throw InputError(file, where[J.name].substr(0, where[J.name].size() - 4) + "after",
                         "names of jobs of this batch", "\"" + d + "\" (job " + J.name + ")");
      if (d == J.name) throw InputError(file, where[J.name], "a job that does not wait for itself", "\"" + d + "\"");
    }
  std::vector<int> state(S.jobs.size(), 0);  // 0 new, 1 on the path, 2 done
  std::function<void(int)> visit = [&](int i) {
    if (state[i] == 2) return;
    if (state[i] == 1)
      throw InputError(file, where[S.jobs[i].name], "jobs whose \"after\" lists form no cycle",
                       "a cycle through job " + S.jobs[i].name);
    state[i] = 1;
    for (const std::string& d : S.jobs[i].after) visit(index[d]);
    state[i] = 2;
  };
  for (size_t i = 0; i < S.jobs.size(); ++i) visit(static_cast<int>(i));
  return S;
}

void CheckBatchOutput(const BatchSpec& spec, const BatchOptions& opt) {
  const fs::path out = fs::absolute(opt.out).lexically_normal();
  const fs::path cwd = fs::current_path();
  const std::string o = out.string(), c = cwd.string();
  if (c == o || (c.size() > o.size() && c.compare(0, o.size(), o) == 0 && c[o.size()] == '/'))
    throw InputError(opt.out, "--out", "a folder other than the current folder or one above it", o);
  const std::string bf = fs::absolute(spec.file).lexically_normal().string();
  if (bf.compare(0, o.size() + 1, o + "/") == 0)
    throw InputError(opt.out, "--out", "a folder that does not hold the batch file", o);
  if (!fs::exists(out)) {
    if (!fs::exists(out.parent_path()))
      throw InputError(opt.out, "--out", "a folder whose parent exists", "no folder " + out.parent_path().string());
    return;
  }
  if (!fs::is_directory(out))
    throw InputError(opt.out, "--out", "a folder (new, empty, or a batch folder with --force)", "a file");
  if (fs::is_empty(out)) return;
  const fs::path record = out / "batch.json";
  bool ours = false;
  if (fs::is_regular_file(record)) {
    try {
      ours = ReadJsonFile(record.string()).value("format", "") == "flywheel-batch-result/1";
    } catch (const InputError&) {
    }
  }
  if (!ours)
    throw InputError(opt.out, "--out", "a new or empty folder, or (with --force) one flywheel batch wrote",
                     "a folder holding other files");
  if (!opt.force)
    throw InputError(opt.out, "--out",
                     "a new or empty folder (it holds an earlier batch: --force runs the jobs again in it)",
                     "an earlier batch's folder");
}

// ---------------------------------------------------------------------------------------
// Running jobs
// ---------------------------------------------------------------------------------------
namespace {

enum Tag : int { kHello = 1, kDone = 2, kBeat = 3, kJob = 10, kStop = 11 };

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

std::string UtcNow() {
  const std::time_t t = std::time(nullptr);
  char b[32];
  std::strftime(b, sizeof b, "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&t));
  return b;
}

std::string SelfExe() {
  std::error_code ec;
  const fs::path p = fs::read_symlink("/proc/self/exe", ec);
  return ec ? std::string("flywheel") : p.string();
}

std::string HostName() {
  char b[256] = {0};
  gethostname(b, sizeof b - 1);
  return b;
}

// What rank 0 sends a rank for one run of a job.
struct Order {
  int job = -1, attempt = 0;
  std::vector<std::string> argv;  // after the executable
  std::string out, stdout_path, stderr_path;
  bool make_out = false;  // simulate: its --out is a prefix inside DIR/<job>/
  double timeout_s = 0.0;
};
struct Outcome {
  int job = -1, attempt = 0;
  int exit_code = -1, signal = 0;  // signal: the child died of it
  bool timed_out = false, started = true;
  double wall_s = 0.0;
  std::string error;  // could not start
};

std::string Pack(const Order& o) {
  mpi::Packer m;
  m.Put<int>(o.job);
  m.Put<int>(o.attempt);
  m.Put<int>(static_cast<int>(o.argv.size()));
  for (const auto& a : o.argv) m.PutString(a);
  m.PutString(o.out);
  m.PutString(o.stdout_path);
  m.PutString(o.stderr_path);
  m.Put<char>(o.make_out);
  m.Put<double>(o.timeout_s);
  return m.bytes();
}
Order UnpackOrder(const std::string& b) {
  mpi::Unpacker u(b);
  Order o;
  o.job = u.Get<int>();
  o.attempt = u.Get<int>();
  const int n = u.Get<int>();
  for (int i = 0; i < n; ++i) o.argv.push_back(u.GetString());
  o.out = u.GetString();
  o.stdout_path = u.GetString();
  o.stderr_path = u.GetString();
  o.make_out = u.Get<char>();
  o.timeout_s = u.Get<double>();
  return o;
}
std::string Pack(const Outcome& o) {
  mpi::Packer m;
  m.Put<int>(o.job);
  m.Put<int>(o.attempt);
  m.Put<int>(o.exit_code);
  m.Put<int>(o.signal);
  m.Put<char>(o.timed_out);
  m.Put<char>(o.started);
  m.Put<double>(o.wall_s);
  m.PutString(o.error);
  return m.bytes();
}
Outcome UnpackOutcome(const std::string& b) {
  mpi::Unpacker u(b);
  Outcome o;
  o.job = u.Get<int>();
  o.attempt = u.Get<int>();
  o.exit_code = u.Get<int>();
  o.signal = u.Get<int>();
  o.timed_out = u.Get<char>();
  o.started = u.Get<char>();
  o.wall_s = u.Get<double>();
  o.error = u.GetString();
  return o;
}

// One job in a child process of the flywheel executable, polled without blocking.
class Child {
 public:
  bool busy() const { return pid_ > 0; }
  const Order& order() const { return order_; }
  // Starts the order; false (with result filled) when it cannot start.
  bool Start(const Order& o, Outcome* fail) {
    order_ = o;
    started_ = Now();
    timed_out_ = false;
    std::error_code ec;
    // A run again after a lost rank, or a batch run again with --force: the job's folder
    // (inside the batch's own folder) starts empty.
    fs::remove_all(o.out, ec);
    if (o.make_out) fs::create_directories(o.out, ec);
    const std::string exe = SelfExe();
    std::vector<std::string> args{exe};
    args.insert(args.end(), o.argv.begin(), o.argv.end());
    std::vector<char*> cargv;
    for (auto& a : args) cargv.push_back(a.data());
    cargv.push_back(nullptr);
    const int fo = ::open(o.stdout_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    const int fe = ::open(o.stderr_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fo < 0 || fe < 0) {
      if (fo >= 0) ::close(fo);
      if (fe >= 0) ::close(fe);
      *fail = Outcome{o.job, o.attempt, -1, 0, false, false, 0.0, "cannot create the log files " + o.stdout_path};
      return false;
    }
    const pid_t parent = getpid();
    const pid_t pid = fork();
    if (pid == 0) {
      // The job dies with its rank (a killed rank leaves no job writing behind it).
      prctl(PR_SET_PDEATHSIG, SIGKILL);
      if (getppid() != parent) _exit(127);
      setpgid(0, 0);
      dup2(fo, 1);
      dup2(fe, 2);
      execv(exe.c_str(), cargv.data());
      _exit(127);
    }
    ::close(fo);
    ::close(fe);
    if (pid < 0) {
      *fail = Outcome{o.job, o.attempt, -1, 0, false, false, 0.0, "fork failed"};
      return false;
    }
    pid_ = pid;
    return true;
  }
  // True when the child has ended (result filled).
  bool Poll(Outcome* r) {
    if (pid_ <= 0) return false;
    if (order_.timeout_s > 0 && !timed_out_ && Now() - started_ > order_.timeout_s) {
      timed_out_ = true;
      kill(-pid_, SIGKILL);
      kill(pid_, SIGKILL);
    }
    int st = 0;
    const pid_t w = waitpid(pid_, &st, WNOHANG);
    if (w != pid_) return false;
    pid_ = -1;
    *r = Outcome{order_.job,
                 order_.attempt,
                 WIFEXITED(st) ? WEXITSTATUS(st) : -1,
                 WIFSIGNALED(st) ? WTERMSIG(st) : 0,
                 timed_out_,
                 true,
                 Now() - started_,
                 ""};
    return true;
  }
  void Kill() {
    if (pid_ > 0) {
      kill(-pid_, SIGKILL);
      kill(pid_, SIGKILL);
      int st;
      waitpid(pid_, &st, 0);
      pid_ = -1;
    }
  }

 private:
  pid_t pid_ = -1;
  Order order_;
  double started_ = 0.0;
  bool timed_out_ = false;
};

volatile std::sig_atomic_t g_signal = 0;
void OnSignal(int s) {
  g_signal = s;
}

void Nap() {
  std::this_thread::sleep_for(std::chrono::milliseconds(10));
}

}  // namespace

int RunBatchWorker(mpi::Session* session) {
  mpi::Packer hello;
  hello.Put<int>(static_cast<int>(getpid()));
  hello.PutString(HostName());
  mpi::Send(0, kHello, hello.bytes());
  Child child;
  double last_beat = Now();
  for (;;) {
    int src = -1, tag = -1;
    if (mpi::Probe(&src, &tag)) {
      const std::string msg = mpi::Recv(src, tag);
      if (tag == kStop) {
        mpi::Unpacker u(msg);
        if (!u.Get<char>()) session->SkipFinalize();
        return 0;
      }
      if (tag == kJob) {
        Outcome fail;
        if (!child.Start(UnpackOrder(msg), &fail)) mpi::Send(0, kDone, Pack(fail));
        last_beat = Now();
      }
      continue;
    }
    Outcome r;
    if (child.Poll(&r)) {
      mpi::Send(0, kDone, Pack(r));
    } else if (child.busy() && Now() - last_beat >= 1.0) {
      mpi::Packer m;
      m.Put<int>(child.order().job);
      mpi::Send(0, kBeat, m.bytes());
      last_beat = Now();
    }
    Nap();
  }
}

namespace {

struct JobState {
  std::string status = "pending";  // pending, running, ok, failed, crashed, timeout, lost, skipped, not_run
  int rank = -1, exit_code = -1, signal = 0, attempts = 0;
  double wall_s = 0.0;
  std::string started_utc, finished_utc, note;
  json runs = json::array();
};
bool Terminal(const std::string& s) {
  return s != "pending" && s != "running";
}

struct RankState {
  std::string state = "starting";  // starting, idle, busy, lost
  int job = -1, pid = 0, jobs_run = 0;
  std::string host;
  double last_heard = 0.0;
};

}  // namespace

int RunBatchRank0(const BatchSpec& spec, const BatchOptions& opt, mpi::Session* session) {
  const int nranks = session->active() ? session->size() : 1;
  const fs::path out = fs::absolute(opt.out).lexically_normal();
  fs::create_directories(out / "logs");
  const int nj = static_cast<int>(spec.jobs.size());
  std::vector<JobState> js(nj);
  std::vector<RankState> rs(nranks);
  const double t_start = Now();
  const std::string utc_start = UtcNow();
  rs[0].state = "idle";
  rs[0].pid = static_cast<int>(getpid());
  rs[0].host = HostName();
  for (auto& r : rs) r.last_heard = t_start;
  std::map<std::string, int> index;
  for (int i = 0; i < nj; ++i) index[spec.jobs[i].name] = i;

  auto order_for = [&](int j) {
    const BatchJob& J = spec.jobs[j];
    Order o;
    o.job = j;
    o.attempt = js[j].attempts;
    o.out = (out / J.name).string();
    o.argv = {J.command, J.config};
    o.argv.insert(o.argv.end(), J.options.begin(), J.options.end());
    o.argv.push_back("--out");
    if (J.command == "simulate") {
      o.argv.push_back((out / J.name / "simulation").string());
      o.make_out = true;
    } else {
      o.argv.push_back(o.out);
    }
    if (opt.force) o.argv.push_back("--force");
    o.stdout_path = (out / "logs" / (J.name + ".stdout")).string();
    o.stderr_path = (out / "logs" / (J.name + ".stderr")).string();
    o.timeout_s = J.timeout_s;
    return o;
  };

  std::string run_status = "running";
  auto write_record = [&]() {
    json j;
    j["format"] = "flywheel-batch-result/1";
    j["batch"] = fs::absolute(spec.file).lexically_normal().string();
    j["name"] = spec.name;
    j["out"] = out.string();
    j["status"] = run_status;
    j["started_utc"] = utc_start;
    j["wall_s"] = Now() - t_start;
    j["mpi"] = {{"built", mpi::Built()}, {"active", session->active()}, {"ranks", nranks}};
    std::map<std::string, int> counts;
    int not_ok = 0;
    for (const auto& s : js) {
      ++counts[s.status];
      if (Terminal(s.status) && s.status != "ok") ++not_ok;
    }
    j["summary"] = counts;
    if (run_status != "running") {
      j["finished_utc"] = UtcNow();
      j["exit_code"] = not_ok == 0 && run_status == "finished" ? 0 : 1;
    }
    json ranks = json::array();
    for (int r = 0; r < nranks; ++r)
      ranks.push_back({{"rank", r},
                       {"state", rs[r].state},
                       {"pid", rs[r].pid},
                       {"host", rs[r].host},
                       {"jobs_run", rs[r].jobs_run},
                       {"job", rs[r].job >= 0 ? json(spec.jobs[rs[r].job].name) : json()}});
    j["ranks"] = ranks;
    json jobs = json::array();
    for (int i = 0; i < nj; ++i) {
      const BatchJob& J = spec.jobs[i];
      const Order o = order_for(i);
      json e = {{"name", J.name},
                {"command", J.command},
                {"status", js[i].status},
                {"exit_code", js[i].exit_code >= 0 ? json(js[i].exit_code) : json()},
                {"signal", js[i].signal ? json(js[i].signal) : json()},
                {"wall_s", js[i].wall_s},
                {"rank", js[i].rank >= 0 ? json(js[i].rank) : json()},
                {"attempts", js[i].attempts},
                {"expected_s", J.expected_s},
                {"out", o.out},
                {"stdout", o.stdout_path},
                {"stderr", o.stderr_path},
                {"argv", o.argv},
                {"after", J.after},
                {"runs", js[i].runs}};
      if (!js[i].started_utc.empty()) e["started_utc"] = js[i].started_utc;
      if (!js[i].finished_utc.empty()) e["finished_utc"] = js[i].finished_utc;
      if (!js[i].note.empty()) e["note"] = js[i].note;
      jobs.push_back(e);
    }
    j["jobs"] = jobs;
    WriteFileAtomic((out / "batch.json").string(), j.dump(1) + "\n");
  };

  auto say = [&](const std::string& s) {
    if (!opt.quiet) std::cerr << "batch: " << s << "\n";
  };

  auto finish = [&](const Outcome& r, int rank) {
    JobState& s = js[r.job];
    s.rank = rank;
    s.exit_code = r.exit_code;
    s.signal = r.signal;
    s.wall_s = r.wall_s;
    s.finished_utc = UtcNow();
    if (!r.started)
      s.status = "failed", s.note = r.error;
    else if (r.timed_out)
      s.status = "timeout";
    else if (r.signal)
      s.status = "crashed";
    else
      s.status = r.exit_code == 0 ? "ok" : "failed";
    s.runs.push_back({{"rank", rank},
                      {"status", s.status},
                      {"exit_code", r.exit_code >= 0 ? json(r.exit_code) : json()},
                      {"wall_s", r.wall_s}});
    char b[160];
    std::snprintf(b, sizeof b, "%s %s on rank %d (exit %d%s, %.1f s)", spec.jobs[r.job].name.c_str(), s.status.c_str(),
                  rank, r.exit_code, r.signal ? (", signal " + std::to_string(r.signal)).c_str() : "", r.wall_s);
    say(b);
  };

  // The job of a rank that is gone: again (lost_retries times) or lost.
  auto lose = [&](int rank, const std::string& why) {
    RankState& R = rs[rank];
    R.state = "lost";
    const int j = R.job;
    R.job = -1;
    say("rank " + std::to_string(rank) + " lost (" + why + ")");
    if (j < 0) return;
    JobState& s = js[j];
    s.runs.push_back({{"rank", rank}, {"status", "lost"}, {"note", why}});
    if (s.attempts <= spec.lost_retries) {
      s.status = "pending";
      say(spec.jobs[j].name + " queued again");
    } else {
      s.status = "lost";
      s.rank = rank;
      s.note = "its rank was lost " + std::to_string(s.attempts) + " times; last: " + why;
    }
  };

  std::signal(SIGTERM, OnSignal);
  std::signal(SIGINT, OnSignal);
  Child local;
  write_record();
  say(std::to_string(nj) + " jobs on " + std::to_string(nranks) + " rank(s); record in " +
      (out / "batch.json").string());
  for (;;) {
    bool changed = false;
    // Messages from the workers.
    int src = -1, tag = -1;
    while (session->active() && mpi::Probe(&src, &tag)) {
      const std::string msg = mpi::Recv(src, tag);
      RankState& R = rs[src];
      if (R.state == "lost") continue;  // late word from a rank already given up
      R.last_heard = Now();
      if (tag == kHello) {
        mpi::Unpacker u(msg);
        R.pid = u.Get<int>();
        R.host = u.GetString();
        R.state = "idle";
        changed = true;
      } else if (tag == kDone) {
        const Outcome r = UnpackOutcome(msg);
        if (r.job == R.job) {
          finish(r, src);
          ++R.jobs_run;
        }
        R.state = "idle";
        R.job = -1;
        changed = true;
      }
    }
    // Rank 0's own job.
    Outcome r0;
    if (local.Poll(&r0)) {
      finish(r0, 0);
      ++rs[0].jobs_run;
      rs[0].state = "idle";
      rs[0].job = -1;
      changed = true;
    }
    // Silent ranks.
    for (int r = 1; r < nranks; ++r)
      if ((rs[r].state == "busy" || rs[r].state == "starting") && Now() - rs[r].last_heard > spec.rank_timeout_s) {
        lose(r, "no word for " + std::to_string(static_cast<int>(spec.rank_timeout_s)) + " s" +
                    (rs[r].state == "starting" ? " after the start" : " while running a job"));
        changed = true;
      }
    // Jobs whose prerequisites failed.
    for (bool again = true; again;) {
      again = false;
      for (int i = 0; i < nj; ++i) {
        if (js[i].status != "pending") continue;
        for (const std::string& d : spec.jobs[i].after) {
          const std::string& ds = js[index[d]].status;
          if (Terminal(ds) && ds != "ok") {
            js[i].status = "skipped";
            js[i].note = "job " + d + " did not succeed (" + ds + ")";
            say(spec.jobs[i].name + " skipped: " + js[i].note);
            again = changed = true;
            break;
          }
        }
      }
    }
    // Hand out ready jobs, longest expected first.
    std::vector<int> ready;
    for (int i = 0; i < nj; ++i) {
      if (js[i].status != "pending") continue;
      bool ok = true;
      for (const std::string& d : spec.jobs[i].after) ok = ok && js[index[d]].status == "ok";
      if (ok) ready.push_back(i);
    }
    std::stable_sort(ready.begin(), ready.end(),
                     [&](int a, int b) { return spec.jobs[a].expected_s > spec.jobs[b].expected_s; });
    size_t next = 0;
    for (int r = 0; r < nranks && next < ready.size() && !g_signal; ++r) {
      if (rs[r].state != "idle") continue;
      const int j = ready[next++];
      ++js[j].attempts;
      const Order o = order_for(j);
      js[j].status = "running";
      js[j].rank = r;
      js[j].started_utc = UtcNow();
      rs[r].state = "busy";
      rs[r].job = j;
      rs[r].last_heard = Now();
      changed = true;
      if (r == 0) {
        Outcome fail;
        if (!local.Start(o, &fail)) {
          finish(fail, 0);
          rs[0].state = "idle";
          rs[0].job = -1;
        }
      } else {
        mpi::Send(r, kJob, Pack(o));
      }
    }
    // Interrupted (Ctrl-C, or the launcher ending every rank after one died).
    if (g_signal) {
      // The record first: Open MPI's launcher sends SIGKILL 1 s after its SIGTERM
      // (odls_base_sigkill_timeout).
      for (int i = 0; i < nj; ++i) {
        if (js[i].status == "running") {
          js[i].status = "lost";
          js[i].note = "the batch was interrupted (signal " + std::to_string(g_signal) +
                       ") while it ran: under a plain mpirun, a rank that dies makes the launcher end every rank "
                       "(mpirun --enable-recovery keeps the others running and the job is run again)";
        } else if (js[i].status == "pending") {
          js[i].status = "not_run";
          js[i].note = "the batch was interrupted (signal " + std::to_string(g_signal) + ") before it started";
        }
      }
      run_status = "interrupted";
      write_record();
      local.Kill();
      session->SkipFinalize();
      say("interrupted by signal " + std::to_string(g_signal) + "; record in " + (out / "batch.json").string());
      return 1;
    }
    bool all_done = true;
    for (const auto& s : js) all_done = all_done && Terminal(s.status);
    // Nobody left to run what is pending (every worker lost and rank 0 idle cannot happen:
    // rank 0 always runs jobs), so all_done is reached.
    if (changed) write_record();
    if (all_done) break;
    Nap();
  }
  bool lost_rank = false;
  for (int r = 1; r < nranks; ++r) lost_rank = lost_rank || rs[r].state == "lost";
  // Stop the workers. Where a rank was lost, nobody finalises (MPI_Finalize would wait for it).
  for (int r = 1; r < nranks; ++r) {
    if (rs[r].state == "lost") continue;
    mpi::Packer m;
    m.Put<char>(!lost_rank);
    mpi::Send(r, kStop, m.bytes());
  }
  if (lost_rank) session->SkipFinalize();
  run_status = "finished";
  write_record();
  int not_ok = 0;
  for (const auto& s : js) not_ok += s.status != "ok";
  say(std::to_string(nj - not_ok) + " of " + std::to_string(nj) + " jobs succeeded; record in " +
      (out / "batch.json").string());
  return not_ok ? 1 : 0;
}

}  // namespace flywheel
