#include "parallel/mpi_env.h"

#include <cstdlib>
#include <stdexcept>

#ifdef FLYWHEEL_HAVE_MPI
#include <mpi.h>
#endif

namespace flywheel::mpi {

bool Built() {
#ifdef FLYWHEEL_HAVE_MPI
  return true;
#else
  return false;
#endif
}

bool Launched() {
  // Open MPI's mpirun, PMIx launchers (srun --mpi=pmix, prterun), PMI-1/2 launchers (MPICH's
  // hydra, srun --mpi=pmi2).
  for (const char* v : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE"})
    if (std::getenv(v)) return true;
  return false;
}

void Unpacker::Need(std::size_t n) const {
  if (pos_ + n > b_.size()) throw std::runtime_error("MPI message shorter than its contents (ranks out of step?)");
}

#ifdef FLYWHEEL_HAVE_MPI

Session::Session() {
  if (!Launched()) return;
  int inited = 0;
  MPI_Initialized(&inited);
  if (!inited) MPI_Init(nullptr, nullptr);
  MPI_Comm_rank(MPI_COMM_WORLD, &rank_);
  MPI_Comm_size(MPI_COMM_WORLD, &size_);
  active_ = true;
}

Session::~Session() {
  if (active_ && finalize_) MPI_Finalize();
}

void Session::Abort(int code) {
  if (active_) MPI_Abort(MPI_COMM_WORLD, code);
  std::exit(code);
}

void Send(int dest, int tag, const std::string& bytes) {
  MPI_Send(bytes.data(), static_cast<int>(bytes.size()), MPI_BYTE, dest, tag, MPI_COMM_WORLD);
}

bool Probe(int* source, int* tag) {
  int flag = 0;
  MPI_Status st;
  MPI_Iprobe(MPI_ANY_SOURCE, MPI_ANY_TAG, MPI_COMM_WORLD, &flag, &st);
  if (!flag) return false;
  *source = st.MPI_SOURCE;
  *tag = st.MPI_TAG;
  return true;
}

std::string Recv(int source, int tag) {
  MPI_Status st;
  MPI_Probe(source, tag, MPI_COMM_WORLD, &st);
  int n = 0;
  MPI_Get_count(&st, MPI_BYTE, &n);
  std::string b(n, '\0');
  MPI_Recv(b.data(), n, MPI_BYTE, source, tag, MPI_COMM_WORLD, MPI_STATUS_IGNORE);
  return b;
}

void Broadcast(std::string* bytes, int root) {
  unsigned long long n = bytes->size();
  MPI_Bcast(&n, 1, MPI_UNSIGNED_LONG_LONG, root, MPI_COMM_WORLD);
  bytes->resize(n);
  MPI_Bcast(bytes->data(), static_cast<int>(n), MPI_BYTE, root, MPI_COMM_WORLD);
}

std::vector<std::string> Gather(const std::string& mine, int root) {
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  int n = static_cast<int>(mine.size());
  std::vector<int> counts(rank == root ? size : 0), displs(rank == root ? size : 0);
  MPI_Gather(&n, 1, MPI_INT, counts.data(), 1, MPI_INT, root, MPI_COMM_WORLD);
  std::string all;
  if (rank == root) {
    int off = 0;
    for (int r = 0; r < size; ++r) {
      displs[r] = off;
      off += counts[r];
    }
    all.resize(off);
  }
  MPI_Gatherv(mine.data(), n, MPI_BYTE, all.data(), counts.data(), displs.data(), MPI_BYTE, root, MPI_COMM_WORLD);
  std::vector<std::string> out;
  if (rank == root)
    for (int r = 0; r < size; ++r) out.push_back(all.substr(displs[r], counts[r]));
  return out;
}

#else  // no MPI: one rank, nothing to send

Session::Session() {}
Session::~Session() {}
void Session::Abort(int code) {
  std::exit(code);
}
void Send(int, int, const std::string&) {
  throw std::logic_error("MPI Send without MPI");
}
bool Probe(int*, int*) {
  return false;
}
std::string Recv(int, int) {
  throw std::logic_error("MPI Recv without MPI");
}
void Broadcast(std::string*, int) {}
std::vector<std::string> Gather(const std::string& mine, int) {
  return {mine};
}

#endif

}  // namespace flywheel::mpi
