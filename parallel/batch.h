// flywheel batch (issue 14): many fit / check / sensitivity / diagnose / simulate / synth
// jobs over MPI ranks. Rank 0 reads the batch config, hands the jobs out dynamically (a
// work queue: the longest expected ready job to the next free rank, rank 0 included) and
// keeps DIR/batch.json. Every rank runs its jobs as child processes of the flywheel
// executable, so a crashing job does not take its rank down; each job writes DIR/<job>/
// exactly as the single command does, its stdout and stderr in DIR/logs/.
//
// A rank that dies (killed, node lost) cannot be caught by MPI itself here (Debian's Open
// MPI has no ULFM). Under `mpirun --enable-recovery` the other ranks live on: rank 0
// notices the dead rank's silence (workers report every second while a job runs) after
// rank_timeout_s and runs its job again elsewhere (lost_retries times), or records it as
// lost. Under a plain mpirun the launcher ends every rank; rank 0 then records the jobs that
// were running as lost and the rest as not run before it exits. Without MPI, or without a
// launcher, the same loop runs the jobs one after another in this process's children.
#pragma once

#include <string>
#include <vector>

#include "parallel/mpi_env.h"

namespace flywheel {

struct BatchJob {
  std::string name, command, config;  // config resolved against the batch file's folder
  std::vector<std::string> options;   // the command's options (batch adds --out, --force)
  std::vector<std::string> after;     // jobs that must succeed first
  double expected_s = 0.0;            // for the order: longest expected first
  double timeout_s = 0.0;             // 0: none
};

struct BatchSpec {
  std::string file, name, description;
  std::vector<BatchJob> jobs;
  double rank_timeout_s = 60.0;  // a busy rank silent this long is lost
  int lost_retries = 1;          // runs again of a job whose rank was lost
};

// Reads and checks a flywheel-batch/1 config (InputError naming file, key and expected).
// out_dir (absolute) replaces "{dir}" in the job strings.
BatchSpec LoadBatchSpec(const std::string& file, const std::string& out_dir);

struct BatchOptions {
  std::string out;     // DIR
  bool force = false;  // reuse a batch folder; passed on to the jobs
  bool quiet = false;
};

// Checks DIR before any work (new, empty, or with --force a batch folder; not an input,
// not the current folder or above it); InputError otherwise.
void CheckBatchOutput(const BatchSpec& spec, const BatchOptions& opt);

// Runs the batch. On rank 0: the exit code (0 every job succeeded, 1 otherwise); on the
// other ranks (which need no spec) 0.
int RunBatchRank0(const BatchSpec& spec, const BatchOptions& opt, mpi::Session* session);
int RunBatchWorker(mpi::Session* session);

}  // namespace flywheel
