// Files in and out (io stage): every input a command reads is recorded, so that no
// output can land on one; every output is checked before any work starts (no clobber,
// writable, not an input, not the current folder); and every write is all-or-nothing.
//
// The no-clobber rule: a command never deletes or overwrites a file it did not create
// unless the user passes --force. A file output must not exist yet; a folder output
// must be new, empty, or a folder this program wrote for the same command (recognised
// by its marker file, kOutputMarker, listing every file it holds).
#pragma once

#include <string>
#include <utility>
#include <vector>

namespace flywheel {

inline constexpr const char* kOutputMarker = ".flywheel-output.json";

// ---- inputs -------------------------------------------------------------------------
// Records a file as an input of this run (its canonical path).
void NoteInput(const std::string& path);
std::vector<std::string> InputsRead();
void ClearInputsRead();
// Reads a whole input file (recorded by NoteInput). InputError naming the file when it
// is missing, not a regular file, unreadable or larger than max_bytes.
std::string ReadInputFile(const std::string& path, const std::string& expected, std::size_t max_bytes);

// ---- output checks --------------------------------------------------------------------
class OutputPlan {
 public:
  explicit OutputPlan(bool force) : force_(force) {}
  // option: how the user named it ("--out"), for messages.
  void AddFile(const std::string& option, const std::string& path);
  // kind: the command whose folder this is ("fit", "sensitivity", "synth").
  void AddDirectory(const std::string& option, const std::string& path, const std::string& kind);
  // Throws InputError for the first output that may not be written; removes stale
  // temporary files of earlier, killed runs next to the outputs.
  void Check() const;

 private:
  struct Target {
    std::string option, path, kind;
    bool directory;
  };
  bool force_;
  std::vector<Target> targets_;
};

// ---- all-or-nothing writers ------------------------------------------------------------
// A temporary file next to the target, then one rename. InputError naming the path.
void WriteFileAtomic(const std::string& path, const std::string& content);
// Several files that belong together (PREFIX.json + PREFIX.csv): all staged first; then
// every existing target but the first is removed, and the files are renamed in order.
// A kill at any point leaves either the old set, or a prefix of the new set with the
// rest absent: never a new file beside an old one of another run.
void WriteFilesAtomic(const std::vector<std::pair<std::string, std::string>>& files);

// A folder written in a hidden staging sibling and put in place by one rename (an
// atomic exchange when the target exists). Destroying it uncommitted removes it.
class StagedDirectory {
 public:
  StagedDirectory(const std::string& target, const std::string& kind);
  ~StagedDirectory();
  StagedDirectory(const StagedDirectory&) = delete;
  StagedDirectory& operator=(const StagedDirectory&) = delete;
  const std::string& path() const { return stage_; }
  // Writes the marker (listing every file staged), then swaps the folder into place.
  void Commit();

 private:
  std::string target_, kind_, stage_;
  bool committed_ = false;
};
void WriteDirectoryAtomic(const std::string& target, const std::string& kind,
                          const std::vector<std::pair<std::string, std::string>>& files);

// Removes temporaries (.NAME.tmp-PID-N, .NAME.staging-PID-N, .NAME.old-PID) next to
// path whose process is gone.
void RemoveStaleTemporaries(const std::string& path);

}  // namespace flywheel
