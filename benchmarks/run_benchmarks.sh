#!/usr/bin/env bash
# C++ (CVODES) vs SciPy (solve_ivp) on the same model, same initial state, same run.
#
#   ./benchmarks/run_benchmarks.sh            (make bench calls this)
#
# Environment:
#   BUILD    build directory (default: build); configured and built here if needed
#   JOBS     parallel build jobs (default: nproc)
#   REPS     Google Benchmark repetitions, best one reported (default: 5)
#   REPEATS  SciPy timing repeats per configuration, best one reported (default: 5)
#   PYTHON   interpreter with SciPy (default: /usr/bin/python3, Debian's python3-scipy)
#   OUT      where the raw outputs go (default: $BUILD/bench)
#
# flywheel_bench is compiled for configs/d12_simple.json at its default operating
# point; the peer gets the same case through `flywheel simulate --export-model`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
BUILD="${BUILD:-build}"
JOBS="${JOBS:-$(nproc 2>/dev/null || echo 2)}"
REPS="${REPS:-5}"
REPEATS="${REPEATS:-5}"
PYTHON="${PYTHON:-/usr/bin/python3}"
OUT="${OUT:-$BUILD/bench}"
CONFIG="configs/d12_simple.json"

if ! "$PYTHON" -c 'import scipy, numpy' 2>/dev/null; then
  echo "run_benchmarks: $PYTHON cannot import scipy and numpy (apt-get install python3-scipy python3-numpy, or set PYTHON)" >&2
  exit 2
fi

# ---- build if needed (incremental: a no-op when up to date) -------------------
if [ ! -f "$BUILD/CMakeCache.txt" ]; then
  cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE=Release
fi
cmake --build "$BUILD" -j "$JOBS" --target flywheel flywheel_bench
mkdir -p "$OUT"

# ---- machine -----------------------------------------------------------------
{
  echo "date:    $(date -u +%Y-%m-%dT%H:%M:%SZ)"
  echo "host:    $(uname -srm)"
  echo "cpu:     $(grep -m1 'model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2- | sed 's/^ *//') x $(nproc)"
  echo "commit:  $(git rev-parse --short HEAD 2>/dev/null || echo '?')$(git diff --quiet 2>/dev/null || echo ' (+ uncommitted changes)')"
  echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
} | tee "$OUT/machine.txt"

# ---- C++: Google Benchmark ---------------------------------------------------------
echo "+ $BUILD/flywheel_bench --benchmark_format=json --benchmark_repetitions=$REPS" >&2
"$BUILD/flywheel_bench" --benchmark_format=json --benchmark_repetitions="$REPS" \
  > "$OUT/bench.json" 2> "$OUT/bench.log"

# ---- SciPy peer on the same case ------------------------------------------------
echo "+ $BUILD/flywheel simulate $CONFIG --export-model $OUT/export.json" >&2
"$BUILD/flywheel" simulate "$CONFIG" --export-model "$OUT/export.json" > "$OUT/simulate.txt"
echo "+ $PYTHON benchmarks/peer_scipy.py $OUT/export.json --repeats $REPEATS" >&2
"$PYTHON" benchmarks/peer_scipy.py "$OUT/export.json" --repeats "$REPEATS" \
  > "$OUT/peer.json" 2> "$OUT/peer.log"
echo "load after:  $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$OUT/machine.txt"

# ---- side-by-side table ------------------------------------------------------------
"$PYTHON" - "$OUT/bench.json" "$OUT/peer.json" <<'PY'
import json, sys

bench = json.load(open(sys.argv[1]))
peer = json.loads(open(sys.argv[2]).read().strip().splitlines()[-1])
if "error" in peer:
    sys.exit("peer: " + peer["error"])

def ms(b, key):
    f = {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}[b["time_unit"]]
    return b[key] * f

# best (minimum) over the repetitions; each repetition is a mean over its iterations
best = {}
for b in bench["benchmarks"]:
    if b.get("run_type") == "aggregate":
        continue
    name = b.get("run_name", b["name"])
    cur = best.setdefault(name, dict(b, real_ms=ms(b, "real_time"), cpu_ms=ms(b, "cpu_time")))
    cur["real_ms"] = min(cur["real_ms"], ms(b, "real_time"))
    cur["cpu_ms"] = min(cur["cpu_ms"], ms(b, "cpu_time"))

cyc, pss, rhs = best["BM_Cycle"], best["BM_PeriodicSolve"], best["BM_Rhs"]
jac = best.get("BM_Jacobian")
tol = peer["tol_rpm"]
# C++ at its loosest tolerance that still stays within tol of the default trace
tols = [b for n, b in best.items() if n.startswith("BM_CycleTol/") and 0 <= b["dspeed_rpm"] <= tol]
cfast = min(tols, key=lambda b: b["cpu_ms"]) if tols else None
sp = peer
fp = peer.get("fastest_passing")

def f(x, fmt):
    return "-" if x is None else format(x, fmt)

cols = [
    ("C++ CVODES BDF", f"rtol {cyc.get('rtol', 1e-8):g} (CVODES default)"),
    ("C++ CVODES BDF", f"rtol {cfast['rtol']:g}" if cfast else "-"),
    (f"SciPy {sp['method']}", f"rtol {sp['rtol']:g}, step<=1deg"),
    (f"SciPy {fp['method']}" if fp else "-",
     (f"rtol {fp['rtol']:g}, step {'<=1deg' if fp['max_step'] else 'free'}" if fp else "")),
]
C = [cyc, cfast]
def cpp(key, fmt):
    return [f(b[key], fmt) if b and key in b else "-" for b in C]
rows = []
rows.append(("time per cycle, wall [ms]", *cpp("real_ms", ".2f"),
             f(sp["time_per_cycle_s"] * 1e3, ".1f"), f(fp and fp["best"] * 1e3, ".1f")))
rows.append(("time per cycle, CPU [ms]", *cpp("cpu_ms", ".2f"),
             f(sp["cpu_per_cycle_s"] * 1e3, ".1f"), f(fp and fp["best_cpu"] * 1e3, ".1f")))
rows.append(("SciPy / C++ per cycle, wall", "", "",
             f(sp["time_per_cycle_s"] * 1e3 / cyc["real_ms"], ".1f") + "x (vs col 1)",
             f(fp and cfast and fp["best"] * 1e3 / cfast["real_ms"], ".1f") + "x (vs col 2)"))
rows.append(("SciPy / C++ per cycle, CPU", "", "",
             f(sp["cpu_per_cycle_s"] * 1e3 / cyc["cpu_ms"], ".1f") + "x (vs col 1)",
             f(fp and cfast and fp["best_cpu"] * 1e3 / cfast["cpu_ms"], ".1f") + "x (vs col 2)"))
rows.append(("RHS evaluations / cycle", *cpp("rhs_per_cycle", ".0f"),
             f(sp["rhs_calls"], "d"), f(fp and fp["rhs_calls"], "d")))
rows.append(("  solve_ivp nfev / njev", "", "", f"{sp['nfev']} / {sp['njev']}",
             f"{fp['nfev']} / {fp['njev']}" if fp else "-"))
rows.append(("steps / cycle", *cpp("steps_per_cycle", ".0f"),
             f(sp["steps"], "d"), f(fp and fp["steps"], "d")))
rows.append(("Jacobian evaluations / cycle", *cpp("jac_per_cycle", ".0f"),
             f(sp["jac_calls"], "d"), f(fp and fp["jac_calls"], "d")))
rows.append(("max |d speed| vs C++ trace [rpm]", f(cyc.get("dspeed_rpm"), ".1e") if "dspeed_rpm" in cyc else "(reference)",
             f(cfast and cfast["dspeed_rpm"], ".1e"),
             f(sp["max_abs_dspeed_rpm"], ".1e"), f(fp and fp["dmax"], ".1e")))
rows.append(("RHS cost, CPU [us]", f(rhs["cpu_ms"] * 1e3, ".3f"), "", f(sp["rhs_us"], ".1f"), ""))
rows.append(("Jacobian df/dy cost, CPU [us]", f(jac and jac["cpu_ms"] * 1e3, ".2f"), "",
             f(sp["jac_us"], ".1f") + " (analytic)", ""))
ce = pss.get("cycle_equivalents", 0)
rows.append(("periodic solve, wall [ms]", f(pss["real_ms"], ".1f"), "",
             f(ce * sp["time_per_cycle_s"] * 1e3, ".0f") + " (est.*)",
             (f(ce * fp["best"] * 1e3, ".0f") + " (est.*)") if fp else ""))
rows.append(("periodic solve, CPU [ms]", f(pss["cpu_ms"], ".1f"), "", "", ""))
rows.append(("  cycle-equivalents", f(ce, ".0f"), "", "", ""))
rows.append(("  CPU per cycle-equivalent [ms]", f(pss["cpu_ms"] / ce if ce else None, ".1f"), "", "", ""))

w0 = max(len(r[0]) for r in rows) + 1
W = 25
print()
print("".ljust(w0) + "".join(c[0].rjust(W) for c in cols))
print("".ljust(w0) + "".join(c[1].rjust(W) for c in cols))
for r in rows:
    print(r[0].ljust(w0) + "".join(str(v).rjust(W) for v in r[1:]))
print()
print("* SciPy periodic solve not implemented: cycle-equivalents x SciPy time per cycle.")
nrep = len([b for b in bench["benchmarks"]
            if b.get("run_name", b["name"]) == "BM_Cycle" and b.get("run_type") != "aggregate"])
print(f"C++: best of {nrep} Google Benchmark repetitions (each a mean over its iterations); "
      f"SciPy: best of {sp['repeats']} solve_ivp calls, Jacobian: {sp['jacobian']}.")
print(f"C++ col 2: loosest BM_CycleTol within {tol} rpm of the default-tolerance periodic trace.")
print(f"Load average at the start of the C++ run: {bench['context'].get('load_avg')}.")
same = sp["cpu_per_cycle_s"] * 1e3 / cyc["cpu_ms"]
matched = fp["best_cpu"] * 1e3 / cfast["cpu_ms"] if fp and cfast else same
print("(CVODES only: the default cycle method is fixed-step RK4 since issue 13; its ratios against the "
      "peer are `make bench-cycle`'s)")
print(f"target C++ (CVODES) >= 100x faster per cycle: {'met' if min(same, matched) >= 100 else 'NOT met'} "
      f"(CPU ratio {same:.1f}x at identical settings, {matched:.1f}x with each side at its "
      f"fastest setting within {tol} rpm)")
PY
