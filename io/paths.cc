#include "io/paths.h"

#include <fcntl.h>
#include <signal.h>
#include <stdio.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "io/errors.h"
#include "io/json_reader.h"
#include "io/limits.h"

namespace flywheel {

namespace fs = std::filesystem;

namespace {

std::mutex g_inputs_mutex;
std::set<std::string>& Inputs() {
  static std::set<std::string> s;
  return s;
}
// (device, inode) of every input, so that a hard link to an input is recognised too.
std::set<std::pair<unsigned long, unsigned long>>& InputInodes() {
  static std::set<std::pair<unsigned long, unsigned long>> s;
  return s;
}
bool Inode(const std::string& p, std::pair<unsigned long, unsigned long>* id) {
  struct stat st;
  if (::stat(p.c_str(), &st) != 0) return false;
  *id = {static_cast<unsigned long>(st.st_dev), static_cast<unsigned long>(st.st_ino)};
  return true;
}

std::atomic<unsigned> g_serial{0};

// The absolute, normalised path with every existing part's links resolved.
fs::path Canonical(const std::string& p) {
  std::error_code ec;
  fs::path a = fs::absolute(fs::path(p), ec);
  if (ec) a = fs::path(p);
  fs::path c = fs::weakly_canonical(a, ec);
  if (ec) return a.lexically_normal();
  return c.lexically_normal();
}

bool Inside(const fs::path& dir, const fs::path& p) {  // p is dir or below it
  auto d = dir.begin(), q = p.begin();
  for (; d != dir.end(); ++d, ++q) {
    if (d->empty()) continue;  // a trailing separator
    if (q == p.end() || *d != *q) return false;
  }
  return true;
}

std::string Errno() {
  return std::strerror(errno);
}

std::string Unique(const std::string& word) {
  return word + "-" + std::to_string(::getpid()) + "-" + std::to_string(g_serial++);
}

fs::path Parent(const fs::path& abs) {
  return abs.has_parent_path() ? abs.parent_path() : fs::path(".");
}

// The nearest existing ancestor folder of p (p itself excluded).
fs::path ExistingAncestor(const fs::path& abs) {
  fs::path d = Parent(abs);
  std::error_code ec;
  while (!d.empty() && !fs::exists(d, ec) && d != d.root_path()) d = d.parent_path();
  return d.empty() ? fs::path("/") : d;
}

// Can a file or folder be created in dir? Tries it.
bool CanCreateIn(const fs::path& dir, std::string* why) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    *why = dir.string() + " is not a folder";
    return false;
  }
  const fs::path probe = dir / ("." + Unique("flywheel-probe"));
  const int fd = ::open(probe.c_str(), O_WRONLY | O_CREAT | O_EXCL, 0600);
  if (fd < 0) {
    *why = "cannot create a file in " + dir.string() + " (" + Errno() + ")";
    return false;
  }
  ::close(fd);
  ::unlink(probe.c_str());
  return true;
}

// The first file in dir that a `kind` run did not write, or "" when there is none.
std::string ForeignFile(const fs::path& dir, const std::string& kind) {
  std::vector<std::string> files;
  std::error_code ec;
  fs::recursive_directory_iterator it(dir, fs::directory_options::skip_permission_denied, ec), end;
  if (ec) return "(the folder cannot be read)";
  long count = 0;
  for (; it != end; it.increment(ec)) {
    if (ec) return "(the folder cannot be read)";
    if (++count > 200000) return "(more than 200000 entries)";
    std::error_code e2;
    if (it->is_directory(e2) && !it->is_symlink(e2)) continue;
    files.push_back(fs::relative(it->path(), dir, e2).generic_string());
  }
  if (files.empty()) return "";
  std::set<std::string> ours;
  bool legacy_campaign = false;
  {
    std::ifstream f(dir / kOutputMarker, std::ios::binary);
    if (f) {
      std::stringstream ss;
      ss << f.rdbuf();
      try {
        const nlohmann::json m = nlohmann::json::parse(ss.str());
        if (m.is_object() && m.value("format", "") == "flywheel-output/1" && m.value("command", "") == kind &&
            m.contains("files") && m["files"].is_array())
          for (const auto& x : m["files"])
            if (x.is_string()) ours.insert(x.get<std::string>());
        ours.insert(kOutputMarker);
      } catch (const nlohmann::json::exception&) {
      }
    }
  }
  if (ours.empty() && kind == "synth") {
    // Campaign folders written before the marker existed: campaign.json says so.
    std::ifstream f(dir / "campaign.json", std::ios::binary);
    if (f) {
      std::stringstream ss;
      ss << f.rdbuf();
      try {
        const nlohmann::json c = nlohmann::json::parse(ss.str());
        legacy_campaign = c.is_object() && c.value("format", "") == "flywheel-campaign/1" &&
                          c.value("generated_by", "").rfind("flywheel synth", 0) == 0;
      } catch (const nlohmann::json::exception&) {
      }
    }
  }
  for (const std::string& f : files) {
    if (ours.count(f)) continue;
    if (legacy_campaign) {
      const std::string top = f.substr(0, f.find('/'));
      if (f == "campaign.json" || f == "spacing.json" || f == "README.md" ||
          ((top == "points" || top == "raw" || top == "truth") && f.find('/') != std::string::npos))
        continue;
    }
    return f;
  }
  return "";
}

// Writes content to a fresh temporary next to target; returns its path.
fs::path StageFile(const fs::path& target, const std::string& content) {
  const fs::path dir = Parent(target);
  const fs::path tmp = dir / ("." + target.filename().string() + "." + Unique("tmp"));
  std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
  if (!f)
    throw InputError(target.string(), "", "a writable location",
                     "cannot create a file in " + dir.string() + " (" + Errno() + ")");
  f.write(content.data(), static_cast<std::streamsize>(content.size()));
  f.flush();
  f.close();
  if (!f) {
    std::error_code ec;
    fs::remove(tmp, ec);
    throw InputError(target.string(), "", "a writable location", "the write failed (disk full?)");
  }
  return tmp;
}

void RenameInto(const fs::path& tmp, const fs::path& target) {
  if (::rename(tmp.c_str(), target.c_str()) != 0) {
    const std::string why = Errno();
    std::error_code ec;
    fs::remove(tmp, ec);
    throw InputError(target.string(), "", "a writable location", "cannot rename into place (" + why + ")");
  }
}

}  // namespace

// ---- inputs -----------------------------------------------------------------------------
void NoteInput(const std::string& path) {
  const std::string c = Canonical(path).string();
  std::pair<unsigned long, unsigned long> id;
  const bool has_id = Inode(c, &id);
  std::lock_guard<std::mutex> lock(g_inputs_mutex);
  Inputs().insert(c);
  if (has_id) InputInodes().insert(id);
}

std::vector<std::string> InputsRead() {
  std::lock_guard<std::mutex> lock(g_inputs_mutex);
  return {Inputs().begin(), Inputs().end()};
}

void ClearInputsRead() {
  std::lock_guard<std::mutex> lock(g_inputs_mutex);
  Inputs().clear();
  InputInodes().clear();
}

std::string ReadInputFile(const std::string& path, const std::string& expected, std::size_t max_bytes) {
  if (path.empty()) throw InputError("<input>", "", expected + " (a file name)", "an empty file name");
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw InputError(path, "", expected, "no such file");
  if (fs::is_directory(st)) throw InputError(path, "", expected, "a folder");
  if (!fs::is_regular_file(st)) throw InputError(path, "", expected, "not a regular file");
  const auto size = fs::file_size(path, ec);
  if (!ec && size > max_bytes)
    throw InputError(path, "", expected + " of at most " + std::to_string(max_bytes >> 20) + " MiB",
                     std::to_string(size) + " bytes");
  std::ifstream f(path, std::ios::binary);
  if (!f) throw InputError(path, "", expected, "a file that cannot be read (" + Errno() + ")");
  NoteInput(path);
  std::string s;
  s.resize(ec ? 0 : static_cast<size_t>(size));
  if (!s.empty()) f.read(&s[0], static_cast<std::streamsize>(s.size()));
  if (!f) throw InputError(path, "", expected, "a file that cannot be read");
  return s;
}

// ---- output checks ----------------------------------------------------------------------
void OutputPlan::AddFile(const std::string& option, const std::string& path) {
  targets_.push_back({option, path, "", false});
}
void OutputPlan::AddDirectory(const std::string& option, const std::string& path, const std::string& kind) {
  targets_.push_back({option, path, kind, true});
}

void OutputPlan::Check() const {
  const std::vector<std::string> inputs = InputsRead();
  std::error_code ec;
  const fs::path cwd = Canonical(fs::current_path(ec).string());
  std::vector<fs::path> seen;
  for (const Target& t : targets_) {
    const std::string what = t.directory ? "an output folder" : "an output file";
    if (t.path.empty()) throw InputError("command line", t.option, what + " path", "an empty string");
    const fs::path abs = Canonical(t.path);
    auto fail = [&](const std::string& expected, const std::string& found) {
      throw InputError(t.path, t.option, expected, found);
    };
    if (abs.filename().empty() || abs.filename() == "." || abs.filename() == "..")
      fail(what + " path that names a file or folder", "\"" + t.path + "\"");
    for (const fs::path& s : seen)
      if (s == abs || (t.directory && Inside(abs, s)) || Inside(s, abs))
        fail("outputs at different places", "the same path (or one inside the other) given twice");
    seen.push_back(abs);
    std::pair<unsigned long, unsigned long> id;
    if (!t.directory && Inode(abs.string(), &id)) {
      std::lock_guard<std::mutex> lock(g_inputs_mutex);
      if (InputInodes().count(id)) fail(what + " that is not one of the command's inputs", "a link to one of them");
    }
    if (t.directory && Inside(abs, cwd))
      fail("an output folder other than the current folder or one above it", "\"" + t.path + "\"");
    for (const std::string& in : inputs) {
      const fs::path ip(in);
      if (ip == abs) fail(what + " that is not one of the command's inputs", "the input " + in);
      if (t.directory && Inside(abs, ip))
        fail("an output folder that holds none of the command's inputs", "the input " + in + " inside it");
    }
    RemoveStaleTemporaries(abs.string());
    const fs::file_status st = fs::symlink_status(abs, ec);
    const bool exists = fs::exists(st);
    if (t.directory) {
      if (exists && !fs::is_directory(fs::status(abs, ec)))
        fail("a folder path", "an existing file (flywheel never replaces a file by a folder)");
      if (exists && !force_) {
        const std::string foreign = ForeignFile(abs, t.kind);
        if (!foreign.empty())
          fail("a new or empty folder, or one that flywheel " + t.kind +
                   " wrote (no command deletes files it did not create; --force replaces the folder)",
               "a folder holding " + foreign);
      }
    } else {
      if (exists && fs::is_directory(fs::status(abs, ec))) fail("a file path", "an existing folder");
      if (exists && !force_)
        fail("a path that does not exist yet (no command overwrites a file it did not create; --force replaces it)",
             "an existing file");
      if (!fs::is_directory(Parent(abs), ec)) fail("a file in an existing folder", "no folder " + Parent(abs).string());
    }
    std::string why;
    if (!CanCreateIn(t.directory ? ExistingAncestor(abs) : Parent(abs), &why)) fail("a writable location", why);
  }
}

// ---- writers ----------------------------------------------------------------------------
void WriteFileAtomic(const std::string& path, const std::string& content) {
  if (path.empty()) throw InputError("command line", "", "an output file path", "an empty string");
  const fs::path target(path);
  RenameInto(StageFile(target, content), target);
}

void WriteFilesAtomic(const std::vector<std::pair<std::string, std::string>>& files) {
  std::vector<fs::path> tmps;
  try {
    for (const auto& [p, c] : files) tmps.push_back(StageFile(fs::path(p), c));
  } catch (...) {
    std::error_code ec;
    for (const auto& t : tmps) fs::remove(t, ec);
    throw;
  }
  std::error_code ec;
  for (size_t i = 1; i < files.size(); ++i) fs::remove(files[i].first, ec);
  for (size_t i = 0; i < files.size(); ++i) {
    try {
      RenameInto(tmps[i], fs::path(files[i].first));
    } catch (...) {
      for (size_t k = i + 1; k < tmps.size(); ++k) fs::remove(tmps[k], ec);
      for (size_t k = 0; k < i; ++k) fs::remove(files[k].first, ec);  // none of the set, not a part
      throw;
    }
  }
}

StagedDirectory::StagedDirectory(const std::string& target, const std::string& kind) : kind_(kind) {
  const fs::path abs = Canonical(target);
  target_ = abs.string();
  std::error_code ec;
  fs::create_directories(Parent(abs), ec);
  if (ec) throw InputError(target, "", "a folder that can be created", "cannot create " + Parent(abs).string());
  const fs::path st = Parent(abs) / ("." + abs.filename().string() + "." + Unique("staging"));
  if (::mkdir(st.c_str(), 0755) != 0)
    throw InputError(target, "", "a writable location",
                     "cannot create a folder in " + Parent(abs).string() + " (" + Errno() + ")");
  stage_ = st.string();
}

StagedDirectory::~StagedDirectory() {
  if (committed_) return;
  std::error_code ec;
  fs::remove_all(stage_, ec);
}

void StagedDirectory::Commit() {
  std::vector<std::string> files;
  std::error_code ec;
  for (fs::recursive_directory_iterator it(stage_, ec), end; !ec && it != end; it.increment(ec))
    if (!it->is_directory()) files.push_back(fs::relative(it->path(), stage_).generic_string());
  std::sort(files.begin(), files.end());
  nlohmann::json m = {{"format", "flywheel-output/1"},
                      {"command", kind_},
                      {"note", "written by flywheel " + kind_ + ": the files it may replace on the next run"},
                      {"files", files}};
  {
    std::ofstream f(fs::path(stage_) / kOutputMarker, std::ios::binary);
    f << m.dump(1) << "\n";
    if (!f) throw InputError(target_, "", "a writable location", "cannot write its marker file");
  }
  if (!fs::exists(fs::symlink_status(target_, ec))) {
    if (::rename(stage_.c_str(), target_.c_str()) != 0)
      throw InputError(target_, "", "a writable location",
                       "cannot rename the staged folder into place (" + Errno() + ")");
  } else {
    // One atomic exchange: the target is at every moment either the old or the new folder.
    if (::renameat2(AT_FDCWD, stage_.c_str(), AT_FDCWD, target_.c_str(), RENAME_EXCHANGE) != 0) {
      const fs::path old =
          Parent(fs::path(target_)) / ("." + fs::path(target_).filename().string() + "." + Unique("old"));
      if (::rename(target_.c_str(), old.c_str()) != 0 || ::rename(stage_.c_str(), target_.c_str()) != 0)
        throw InputError(target_, "", "a replaceable folder", "cannot rename into place (" + Errno() + ")");
      fs::remove_all(old, ec);
    } else {
      fs::remove_all(stage_, ec);  // the old folder, now under the staging name
    }
  }
  committed_ = true;
}

void WriteDirectoryAtomic(const std::string& target, const std::string& kind,
                          const std::vector<std::pair<std::string, std::string>>& files) {
  StagedDirectory d(target, kind);
  for (const auto& [rel, content] : files) {
    const fs::path p = fs::path(d.path()) / rel;
    std::error_code ec;
    fs::create_directories(p.parent_path(), ec);
    std::ofstream f(p, std::ios::binary);
    f.write(content.data(), static_cast<std::streamsize>(content.size()));
    f.close();
    if (!f) throw InputError(target, "", "a writable location", "cannot write " + rel + " (disk full?)");
  }
  d.Commit();
}

void RemoveStaleTemporaries(const std::string& path) {
  const fs::path abs = Canonical(path);
  const std::string prefix = "." + abs.filename().string() + ".";
  std::error_code ec;
  for (fs::directory_iterator it(Parent(abs), ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.rfind(prefix, 0) != 0) continue;
    std::string rest = name.substr(prefix.size());
    std::string word;
    for (const char* w : {"tmp", "staging", "old", "flywheel-probe"})
      if (rest.rfind(w, 0) == 0) word = w;
    if (word.empty()) continue;
    rest = rest.substr(word.size());
    if (!rest.empty() && rest[0] == '-') rest = rest.substr(1);
    size_t k = 0;
    while (k < rest.size() && std::isdigit(static_cast<unsigned char>(rest[k]))) ++k;
    bool stale;
    if (k == 0) {
      stale = rest.empty();  // written by an older version without a process id
    } else {
      const long pid = std::strtol(rest.substr(0, k).c_str(), nullptr, 10);
      stale = pid != ::getpid() && ::kill(static_cast<pid_t>(pid), 0) != 0 && errno == ESRCH;
    }
    if (stale) {
      std::error_code e2;
      fs::remove_all(it->path(), e2);
    }
  }
}

}  // namespace flywheel
