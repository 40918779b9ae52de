#!/usr/bin/env bash
# Calibration benchmarks (estimator/fit.h): Jacobian by sensitivities vs central
# differences, the 10-parameter x 20-point fit against its 30 s target (and the same
# fit with a function tolerance above the cost's noise floor), scaling with
# points and threads, and the reduced fit against the SciPy peer. Prints everything;
# raw outputs go to $OUT. Results and their reading: benchmarks/RESULTS.md
# ("Calibration benchmarks").
#
#   ./benchmarks/run_fit_benchmarks.sh
#
# Environment:
#   BUILD        build directory (default: build-bench), configured Release and built here
#   JOBS         parallel build jobs (default: 2)
#   OUT          raw outputs (default: $BUILD/fit-bench)
#   REPS         repetitions of each timing in the Jacobian benchmark (default: 5)
#   EVAL_REPS    repetitions of the whole-problem evaluations (default: 2)
#   POINTS       point counts of the scaling benchmarks (default: 2,5,10,20)
#   THREADS      thread counts of the scaling benchmarks (default: 1,2)
#   SCALING_FITS 0 skips the scaling fits (the longest part, about 2 min on 2 cores) (default: 1)
#   PEER_MATCHED 1 also runs the peer at the C++ fit's periodic tolerances (default: 1)
#   PYTHON       interpreter with SciPy (default: /usr/bin/python3)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
BUILD="${BUILD:-build-bench}"
JOBS="${JOBS:-2}"
OUT="${OUT:-$BUILD/fit-bench}"
REPS="${REPS:-5}"
EVAL_REPS="${EVAL_REPS:-2}"
POINTS="${POINTS:-2,5,10,20}"
THREADS="${THREADS:-1,2}"
SCALING_FITS="${SCALING_FITS:-1}"
PEER_MATCHED="${PEER_MATCHED:-1}"
PYTHON="${PYTHON:-/usr/bin/python3}"
FW="$BUILD/flywheel"
BF="$BUILD/flywheel_bench_fit"
TIME=/usr/bin/time

if [ ! -x "$TIME" ]; then
  echo "run_fit_benchmarks: $TIME (GNU time) is needed for CPU times (apt-get install time)" >&2
  exit 2
fi
if ! "$PYTHON" -c 'import scipy, numpy' 2>/dev/null; then
  echo "run_fit_benchmarks: $PYTHON cannot import scipy and numpy (set PYTHON)" >&2
  exit 2
fi

# ---- configure and build (Release) ------------------------------------------------
cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE=Release > /dev/null
cmake --build "$BUILD" -j "$JOBS" --target flywheel flywheel_bench_fit
mkdir -p "$OUT"

load() { cut -d' ' -f1-3 /proc/loadavg; }
# timed CMD...: runs CMD, appends "wall user sys" to $OUT/$TAG.time
timed() {
  local tag="$1"; shift
  echo "+ $*   (load $(load))" >&2
  "$TIME" -o "$OUT/$tag.time" -f "%e %U %S" "$@"
}

# ---- machine -------------------------------------------------------------------------
{
  echo "date:    $(date -u +%Y-%m-%dT%H:%M:%SZ)"
  echo "host:    $(uname -srm)"
  echo "cpu:     $(grep -m1 'model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2- | sed 's/^ *//') x $(nproc)"
  echo "commit:  $(git rev-parse --short HEAD 2>/dev/null || echo '?')$( [ -n "$(git status --porcelain 2>/dev/null)" ] && echo ' (+ uncommitted changes)')"
  echo "load at start: $(load)"
} | tee "$OUT/machine.txt"

# ---- 1. Jacobian: sensitivities vs central differences ---------------------------------
echo
echo "+ $BF --sections jacobian --reps $REPS" >&2
"$BF" --sections jacobian --reps "$REPS" | tee "$OUT/jacobian.txt"

# ---- 2. the 10 x 20 fit (target < 30 s, 2 threads) --------------------------------------
# bench_10x20.json as the fit defaults have it; bench_10x20_ftol.json the same with
# function_tolerance 1e-5 (above the cost's noise floor).
for cfg in bench_10x20 bench_10x20_ftol; do
  echo
  echo "== 2. Fit of 10 parameters on 20 points: $FW fit configs/fits/$cfg.json --quiet =="
  echo "load average at start: $(load); $("$BF" --sections capacity | tail -1)"
  timed "fit_$cfg" "$FW" fit "configs/fits/$cfg.json" --quiet --out "$OUT/fit_$cfg" > "$OUT/fit_$cfg.txt"
  cat "$OUT/fit_$cfg.txt"
  "$PYTHON" - "$OUT/fit_$cfg/fit.json" "$OUT/fit_$cfg.time" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
wall, user, sys_ = map(float, open(sys.argv[2]).read().split()[-3:])
print(f"\nprocess: wall {wall:.1f} s, CPU {user + sys_:.1f} s (user {user:.1f}, sys {sys_:.1f}), CPU/wall {(user + sys_) / wall:.2f}")
print(f"fit.json: wall_seconds {r['wall_seconds']:.1f}, iterations {r['iterations']}, termination {r['termination']}: {r['message']}")
print(f"          cost {r['initial_cost']:.6g} -> {r['final_cost']:.7g}, failed evaluations {r['failed_evaluations']}")
print(f"target < 30 s wall: {'met' if r['wall_seconds'] < 30 else 'NOT met'} ({r['wall_seconds']:.1f} s)")
PY
done
"$PYTHON" - "$OUT/fit_bench_10x20/fit.json" "$OUT/fit_bench_10x20_ftol/fit.json" <<'PY'
import json, sys
a, b = (json.load(open(f)) for f in sys.argv[1:3])
print("\nestimates, function_tolerance 1e-8 (default) vs 1e-5: difference in units of the default fit's sd")
for ea, eb in zip(a["estimates"], b["estimates"]):
    d = (eb["value"] - ea["value"]) / ea["sd_value"] if ea["sd_value"] > 0 else float("nan")
    print(f"  {ea['name']:<34} {ea['value']:>14.7g} {eb['value']:>14.7g}  {d:+.3f} sd")
print(f"  final cost {a['final_cost']:.7g} vs {b['final_cost']:.7g}; iterations {a['iterations']} vs {b['iterations']}; "
      f"wall {a['wall_seconds']:.1f} vs {b['wall_seconds']:.1f} s")
PY

# ---- 3. scaling with points and threads ------------------------------------------------
echo
SECT=evaluation
[ "$SCALING_FITS" = 1 ] && SECT=evaluation,fit
echo "+ $BF --sections $SECT --points $POINTS --threads $THREADS --fit-points $POINTS --fit-threads $THREADS --eval-reps $EVAL_REPS" >&2
"$BF" --sections "$SECT" --points "$POINTS" --threads "$THREADS" --fit-points "$POINTS" \
  --fit-threads "$THREADS" --eval-reps "$EVAL_REPS" | tee "$OUT/scaling.txt"

# ---- 4. the reduced fit against the SciPy peer ------------------------------------------
echo
echo "== 4. Reduced fit (configs/fits/peer_reduced.json): C++ vs SciPy peer =="
echo "load average at start: $(load); $("$BF" --sections capacity | tail -1)"
timed cpp_t2 "$FW" fit configs/fits/peer_reduced.json --quiet --out "$OUT/peer_cpp_t2" > /dev/null
timed cpp_t1 "$FW" fit configs/fits/peer_reduced.json --quiet --threads 1 --out "$OUT/peer_cpp_t1" > /dev/null
timed peer "$PYTHON" benchmarks/peer_fit_scipy.py --flywheel "$FW" > "$OUT/peer.json" 2> "$OUT/peer.log"
if [ "$PEER_MATCHED" = 1 ]; then
  timed peer_matched "$PYTHON" benchmarks/peer_fit_scipy.py --flywheel "$FW" --pss-tol-speed 1e-5 --pss-tol-angle 1e-8 \
    > "$OUT/peer_matched.json" 2> "$OUT/peer_matched.log"
fi
"$PYTHON" - "$OUT" "$PEER_MATCHED" <<'PY'
import json, os, sys
out, matched = sys.argv[1], sys.argv[2] == "1"
def tm(tag):
    w, u, s = map(float, open(os.path.join(out, tag + ".time")).read().split()[-3:])
    return w, u + s
def last_json(f):
    return json.loads(open(os.path.join(out, f)).read().strip().splitlines()[-1])
c2 = json.load(open(os.path.join(out, "peer_cpp_t2", "fit.json")))
c1 = json.load(open(os.path.join(out, "peer_cpp_t1", "fit.json")))
cols = [("C++ fit, 2 threads", c2, tm("cpp_t2")), ("C++ fit, 1 thread", c1, tm("cpp_t1"))]
peers = [("SciPy peer (default)", last_json("peer.json"), tm("peer"))]
if matched:
    peers.append(("SciPy peer, C++ PSS tol", last_json("peer_matched.json"), tm("peer_matched")))
names = ["mass.flywheel.inertia", "element.shaft_6_fw.stiffness", "pressure.shift"]
W = 26
hdr = [c[0] for c in cols] + [p[0] for p in peers]
print("".ljust(44) + "".join(h.rjust(W) for h in hdr))
def row(label, vals):
    print(label.ljust(44) + "".join(str(v).rjust(W) for v in vals))
row("process wall [s]", [f"{c[2][0]:.2f}" for c in cols] + [f"{p[2][0]:.2f}" for p in peers])
row("process CPU [s]", [f"{c[2][1]:.2f}" for c in cols] + [f"{p[2][1]:.2f}" for p in peers])
row("fit wall [s] (C++ wall_seconds / peer wall_s)", [f"{c[1]['wall_seconds']:.2f}" for c in cols] + [f"{p[1]['wall_s']:.2f}" for p in peers])
row("fit CPU [s] (peer cpu_s)", ["" for c in cols] + [f"{p[1]['cpu_s']:.2f}" for p in peers])
row("final cost", [f"{c[1]['final_cost']:.6f}" for c in cols] + [f"{p[1]['cost']:.6f}" for p in peers])
row("iterations / nfev+njev", [str(c[1]["iterations"]) for c in cols] + [f"{p[1]['nfev']}+{p[1]['njev']}" for p in peers])
row("residual evaluations (peer)", ["" for c in cols] + [str(p[1]["residual_evaluations"]) for p in peers])
row("periodic-solve cycles (peer; C++: below)", ["" for c in cols] + [str(p[1]["pss_cycles"]) for p in peers])
row("PSS tol speed [rad/s] / angle [rad]", ["1e-05 / 1e-08"] * 2 + [f"{p[1]['pss_tol_speed']:g} / {p[1]['pss_tol_angle']:g}" for p in peers])
for n in names:
    cv = [next(e["value"] for e in c[1]["estimates"] if e["name"] == n) for c in cols]
    row(n, [f"{v:.7g}" for v in cv] + [f"{p[1]['params'][n]:.7g}" for p in peers])
print()
ref = cols[0]
for lab, p, t in peers:
    print(f"{lab} / C++ 2 threads: wall {t[0] / ref[2][0]:.2f}x, CPU {t[1] / ref[2][1]:.2f}x;"
          f"  / C++ 1 thread: wall {t[0] / cols[1][2][0]:.2f}x, CPU {t[1] / cols[1][2][1]:.2f}x  (process times)")
pv = peers[0][1]["params"]
open(os.path.join(out, "peer_values.txt"), "w").write(",".join(repr(pv[n]) for n in names))
PY
echo "+ $BF --sections peer --peer-values $(cat "$OUT/peer_values.txt")" >&2
"$BF" --sections peer --peer-values "$(cat "$OUT/peer_values.txt")" | tee "$OUT/peer_counts.txt"
echo
echo "load at end: $(load)" | tee -a "$OUT/machine.txt"
