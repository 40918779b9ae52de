// flywheel batch (issue 14): many jobs over MPI ranks, or one after another without MPI.
#include <filesystem>
#include <iostream>

#include "cli/common.h"
#include "parallel/batch.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel batch BATCH.json [--out DIR] [--force] [--quiet]
       mpirun -n N flywheel batch BATCH.json --out DIR      (srun under Slurm)

Runs the jobs of BATCH.json (format flywheel-batch/1, see README "Batches and MPI"):
fit, check, sensitivity, diagnose, simulate or synth, each with its config and
options, optionally over a grid of placeholder values and after other jobs. Under
an MPI launcher rank 0 hands the ready jobs out dynamically, the longest expected
first, to every rank (itself included); without one (or in a build without MPI)
the jobs run one after another. Each job runs as a child process of flywheel and
writes DIR/<job>/ exactly as the command does alone (simulate: DIR/<job>/simulation.json
and .csv), its stdout and stderr in DIR/logs/. DIR/batch.json records, kept up to
date while the batch runs, every job's status (ok, failed, crashed, timeout, lost,
skipped, not_run), exit code, wall time and rank. A failed job is recorded and the
batch goes on. A rank that dies: under mpirun --enable-recovery its job runs again
on another rank; under a plain mpirun every rank is ended and the record says
which jobs were lost and which not run.

options:
  --out DIR   the batch's folder (default batch-<name> in the current folder): new
              or empty; with --force a folder an earlier batch wrote (its jobs'
              folders are replaced, and the jobs get --force)
  --quiet     no progress lines
  --help      this text

exit codes: 0 every job succeeded, 1 a job did not, 2 bad input
)";
}  // namespace

int RunBatch(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"out"}, {"help", "force", "quiet"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  mpi::Session session;
  if (session.active() && session.rank() > 0) return RunBatchWorker(&session);
  // Rank 0 (or the only process). A bad input ends every rank.
  try {
    if (a.positional.size() != 1) throw UsageError("expected one batch config");
    BatchOptions opt;
    opt.force = a.Has("force");
    opt.quiet = a.Has("quiet");
    std::string name;
    {
      // The default folder needs the batch's name: read it once without {dir}.
      const std::string probe = std::filesystem::absolute("batch-out").string();
      name = LoadBatchSpec(a.positional[0], probe).name;
    }
    opt.out = a.Get("out", "batch-" + name);
    const BatchSpec spec =
        LoadBatchSpec(a.positional[0], std::filesystem::absolute(opt.out).lexically_normal().string());
    CheckBatchOutput(spec, opt);
    return RunBatchRank0(spec, opt, &session);
  } catch (const InputError& e) {
    std::cerr << "flywheel: error: " << e.what() << "\n";
    if (session.active() && session.size() > 1) session.Abort(kBadInput);
    return kBadInput;
  } catch (const UsageError& e) {
    std::cerr << "flywheel batch: " << e.what() << " (see --help)\n";
    if (session.active() && session.size() > 1) session.Abort(kBadInput);
    return kBadInput;
  }
}

}  // namespace flywheel::cli
