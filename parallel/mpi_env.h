// The one place that talks to MPI (parallel stage, issue 14). Everything here compiles
// without MPI too (FLYWHEEL_HAVE_MPI unset): there is then one rank and nothing to send.
//
// MPI is started only when a launcher started this process (mpirun / mpiexec / srun set
// their rank variables): a plain `flywheel batch` or `fit --distributed` runs as one
// process without touching MPI, so a build with MPI behaves like one without it there.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace flywheel::mpi {

// Built with MPI.
bool Built();
// Started by an MPI launcher (its rank variables are in the environment).
bool Launched();

// MPI_Init on construction when Built() && Launched(), MPI_Finalize on destruction unless
// SkipFinalize() was called (a lost rank makes the survivors' finalize wait for ever).
class Session {
 public:
  Session();
  ~Session();
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;
  bool active() const { return active_; }
  int rank() const { return rank_; }
  int size() const { return size_; }
  void SkipFinalize() { finalize_ = false; }
  // Ends every rank with this exit code (MPI_Abort), for an error that leaves the others
  // waiting in a collective.
  [[noreturn]] void Abort(int code);

 private:
  bool active_ = false, finalize_ = true;
  int rank_ = 0, size_ = 1;
};

// Byte messages on MPI_COMM_WORLD (only with an active session).
void Send(int dest, int tag, const std::string& bytes);
// A message waiting from any rank? Fills its source and tag.
bool Probe(int* source, int* tag);
// Receives a message (blocking) from source with tag.
std::string Recv(int source, int tag);
// Broadcast from root (every rank calls it; *bytes holds root's message afterwards).
void Broadcast(std::string* bytes, int root);
// Every rank's bytes on root (root gets one entry per rank; the others an empty list).
std::vector<std::string> Gather(const std::string& mine, int root);

// A little binary writer/reader for the messages (same binary on every rank).
class Packer {
 public:
  template <class T>
  void Put(const T& v) {
    const char* p = reinterpret_cast<const char*>(&v);
    buf_.append(p, sizeof(T));
  }
  void PutString(const std::string& s) {
    Put<std::uint64_t>(s.size());
    buf_.append(s);
  }
  void PutDoubles(const double* d, std::size_t n) {
    Put<std::uint64_t>(n);
    buf_.append(reinterpret_cast<const char*>(d), n * sizeof(double));
  }
  const std::string& bytes() const { return buf_; }
  std::string& bytes() { return buf_; }

 private:
  std::string buf_;
};

class Unpacker {
 public:
  explicit Unpacker(const std::string& b) : b_(b) {}
  template <class T>
  T Get() {
    T v;
    Need(sizeof(T));
    std::copy(b_.data() + pos_, b_.data() + pos_ + sizeof(T), reinterpret_cast<char*>(&v));
    pos_ += sizeof(T);
    return v;
  }
  std::string GetString() {
    const auto n = Get<std::uint64_t>();
    Need(n);
    std::string s = b_.substr(pos_, n);
    pos_ += n;
    return s;
  }
  std::vector<double> GetDoubles() {
    const auto n = Get<std::uint64_t>();
    Need(n * sizeof(double));
    std::vector<double> v(n);
    std::copy(b_.data() + pos_, b_.data() + pos_ + n * sizeof(double), reinterpret_cast<char*>(v.data()));
    pos_ += n * sizeof(double);
    return v;
  }
  bool done() const { return pos_ == b_.size(); }

 private:
  void Need(std::size_t n) const;
  const std::string& b_;
  std::size_t pos_ = 0;
};

}  // namespace flywheel::mpi
