#!/usr/bin/env bash
# Issue 14's figures (benchmarks/RESULTS.md, "Batch and distributed fit over MPI"):
#   1. batch throughput: the same batch of small fits at 1, 2 and 3 ranks;
#   2. fit --distributed at 1, 2 and 3 ranks against the one-process fit, with the bytes
#      per evaluation and the time of a round (broadcast, blocks, gather) from its stderr line.
# usage: benchmarks/run_mpi_benchmarks.sh [BUILD] [REPEATS]
set -euo pipefail
BUILD=${1:-build}
REP=${2:-1}
FW=$(realpath "$BUILD/flywheel")
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
export OMPI_MCA_btl_vader_single_copy_mechanism=none
[ "$(id -u)" -eq 0 ] && export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
now() { date +%s.%N; }

cat > "$tmp/batch.json" <<JSON
{"format": "flywheel-batch/1", "name": "bench",
 "jobs": [{"name": "fit_{k}", "command": "fit", "config": "$root/tests/data/fit_small_truth.json",
           "options": {"quiet": true, "threads": 1}, "grid": {"k": [1, 2, 3, 4, 5, 6]}}]}
JSON
echo "== batch: 6 fits of tests/data/fit_small_truth.json (threads 1)"
for n in 1 2 3; do
  for r in $(seq "$REP"); do
    t0=$(now)
    mpirun --oversubscribe -n "$n" "$FW" batch "$tmp/batch.json" --out "$tmp/b_${n}_$r" --quiet
    t1=$(now)
    python3 - "$tmp/b_${n}_$r/batch.json" "$n" "$t0" "$t1" <<'PY'
import json, sys
b = json.load(open(sys.argv[1])); n = int(sys.argv[2]); w = float(sys.argv[4]) - float(sys.argv[3])
jobs = sum(j["wall_s"] for j in b["jobs"])
print(f"ranks {n}: wall {w:.1f} s, {6 / w * 60:.1f} jobs/min, sum of job times {jobs:.1f} s, "
      f"ok {b['summary'].get('ok', 0)}")
PY
  done
done

cat > "$tmp/fit.json" <<JSON
{"format": "flywheel-fit/1", "name": "bench_dist", "engine": "$root/configs/d12_simple.json",
 "data": {"campaign": "$root/datasets/d12_simple_truth/campaign.json", "holdout": ["1500rpm_50pct"]},
 "instruments": ["s6", "rotec"], "pressure_uncertainty": "off",
 "parameters": [{"name": "mass.flywheel.inertia", "initial_factor": 0.9},
                {"name": "element.shaft_6_fw.stiffness", "initial_factor": 1.15},
                {"name": "element.damper.stiffness", "initial_factor": 0.85},
                {"name": "element.damper.damping", "initial_factor": 1.2},
                {"name": "mass.damper_ring.inertia", "initial_factor": 0.9},
                {"name": "pressure.shift", "initial": 0.005}],
 "options": {"threads": 1, "max_iterations": 3}}
JSON
echo "== fit: d12_simple_truth, 3 fitted points x 2 instruments (6 blocks) + 2 held out, 6 parameters, at most 3 iterations"
for r in $(seq "$REP"); do
  for th in 1 2; do
    t0=$(now); "$FW" fit "$tmp/fit.json" --quiet --threads $th --json > "$tmp/serial_$th.json"; t1=$(now)
    python3 -c "print(f'one process, threads $th: wall {float($t1) - float($t0):.1f} s')"
  done
  for n in 1 2 3; do
    t0=$(now)
    mpirun --oversubscribe -n "$n" "$FW" fit "$tmp/fit.json" --distributed --json > "$tmp/dist_$n.json" 2> "$tmp/dist_$n.err"
    t1=$(now)
    python3 -c "print(f'--distributed, {$n} ranks: wall {float($t1) - float($t0):.1f} s')"
    grep "fit --distributed:" "$tmp/dist_$n.err" || true
    python3 - "$tmp/serial_1.json" "$tmp/dist_$n.json" <<'PY'
import json, sys
a, b = (json.load(open(f)) for f in sys.argv[1:3])
for j in (a, b): j.pop("wall_seconds", None)
print("  fit.json equal to the one-process fit (bit for bit):", a == b)
PY
  done
done
