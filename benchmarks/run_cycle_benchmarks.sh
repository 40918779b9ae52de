#!/usr/bin/env bash
# Issue 13: forward cycles, C++ (fixed-step RK4 and ABM4 PECE, each at the step count its
# own certification gives, and CVODES BDF) against the SciPy peer, both sides in the same
# run, per case:
# d12_simple at 1000 / 1500 / 1900 rpm, d12_testbed and d12_truck_moa at their defaults.
#
#   ./benchmarks/run_cycle_benchmarks.sh          (make bench-cycle calls this)
#
# Environment: BUILD (default build), REPS (C++ best of, default 5), REPEATS (SciPy best
# of, default 3), PYTHON (default /usr/bin/python3), OUT (default $BUILD/bench-cycle),
# CASES (a subset of the case names below, space separated), BIN (where the binaries are,
# default $BUILD), SKIP_BUILD=1 (use the binaries as they are), PEER_METHODS (solve_ivp
# methods the peer tries, default LSODA,RK45,DOP853: the ones that were its fastest within
# 0.01 rpm in every earlier run; BDF and Radau were 3-10x slower per cycle).
#
# Reference: every case is exported (flywheel simulate --export-model) from a CVODES BDF
# solve at rtol 1e-12 (benchmarks/reference_solver.json), so the C++ methods and the peer
# are measured against the same accurate trace. The export's "rtol" is then set back to
# the project's former default 1e-8, where the peer starts its own tolerance scan
# (peer_scipy.py: same settings, then rtol ×10, ×100, … while within 0.01 rpm).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
BUILD="${BUILD:-build}"
REPS="${REPS:-5}"
REPEATS="${REPEATS:-3}"
PYTHON="${PYTHON:-/usr/bin/python3}"
OUT="${OUT:-$BUILD/bench-cycle}"
ALL="simple_1000 simple_1500 simple_1900 testbed moa"
CASES="${CASES:-$ALL}"
BIN="${BIN:-$BUILD}"
mkdir -p "$OUT"
[ "${SKIP_BUILD:-0}" = 1 ] || cmake --build "$BUILD" -j 2 --target flywheel flywheel_bench_cycle >&2

engine_of() {
  case "$1" in
    simple_*) echo configs/d12_simple.json ;;
    testbed) echo configs/d12_testbed.json ;;
    moa) echo configs/d12_truck_moa.json ;;
  esac
}
op_of() {
  case "$1" in
    simple_1000) echo configs/operating_points/d12_1000rpm_1700Nm.json ;;
    simple_1500) echo configs/operating_points/d12_1500rpm_1700Nm.json ;;
    simple_1900) echo configs/operating_points/d12_1900rpm_1700Nm.json ;;
    testbed) echo configs/operating_points/d12_1500rpm_1700Nm.json ;;
    moa) echo configs/operating_points/d12_truck_1500rpm_1700Nm.json ;;
  esac
}

{
  echo "date:   $(date -u +%Y-%m-%dT%H:%M:%SZ)"
  echo "host:   $(uname -srm), $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//') x $(nproc)"
  echo "commit: $(git rev-parse --short HEAD)$(git diff --quiet || echo ' (+ uncommitted changes)')"
  echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
} | tee "$OUT/machine.txt" >&2

for c in $CASES; do
  e=$(engine_of "$c"); o=$(op_of "$c")
  echo "+ $c: $e at $o" >&2
  "$BIN/flywheel" simulate "$e" --op "$o" --solver benchmarks/reference_solver.json \
    --export-model "$OUT/$c.export.json" --force > "$OUT/$c.simulate.txt"
  "$PYTHON" -c 'import json,sys; p=sys.argv[1]; j=json.load(open(p)); j["rtol"]=1e-8; json.dump(j,open(p,"w"))' \
    "$OUT/$c.export.json"
  # C++ and peer one after the other, per case, so both see the same machine load.
  echo "  load $(cut -d' ' -f1 /proc/loadavg): C++" >&2
  "$BIN/flywheel_bench_cycle" "$e" --op "$o" --reps "$REPS" > "$OUT/$c.cpp.json"
  echo "  load $(cut -d' ' -f1 /proc/loadavg): peer" >&2
  "$PYTHON" benchmarks/peer_scipy.py "$OUT/$c.export.json" --repeats "$REPEATS" --methods "${PEER_METHODS:-LSODA,RK45,DOP853}" \
    > "$OUT/$c.peer.json" 2> "$OUT/$c.peer.log" || true
done
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$OUT/machine.txt" >&2

"$PYTHON" - "$OUT" $CASES <<'PY'
import json, sys
out, cases = sys.argv[1], sys.argv[2:]
def last_json(p):
    return json.loads(open(p).read().strip().splitlines()[-1])
rows = []
for c in cases:
    cpp = json.load(open(f"{out}/{c}.cpp.json"))
    peer = last_json(f"{out}/{c}.peer.json")
    if "error" in peer:
        print(f"{c}: peer: {peer['error']}"); continue
    cand = [peer] + ([peer["fastest_passing"]] if "fastest_passing" in peer else [])
    # the peer's fastest run within 0.01 rpm (CPU), same-settings winner or loosened
    best = min(cand, key=lambda x: x.get("cpu_per_cycle_s", x.get("best_cpu", 1e9)))
    pcpu = best.get("cpu_per_cycle_s", best.get("best_cpu")) * 1e3
    pname = f"{best['method']} rtol {best['rtol']:.0e}"
    rk = cpp.get("cycle_rk4")
    ab = cpp.get("cycle_abm4")
    pr, pa = cpp["pss_rk4"], cpp["pss_abm4"]
    bdf = cpp["cycle_cvodes_bdf_1e-8"]
    d, b = cpp["pss_default"], cpp["pss_cvodes_bdf"]
    tr = cpp.get("transient_cycles_to_0.01rpm")
    rows.append(dict(case=c, rpm=cpp["speed_rpm"], n=d["steps_per_cycle"], lam=d["lambda_max_per_rad"],
                     est=d["error_estimate_rpm"], err=d["true_error_rpm"], bdf_err=b["true_error_rpm"],
                     rk_ms=rk and rk["cpu_ms"], rk_rhs=rk and rk["rhs_per_cycle"], rk_err=rk and rk["error_rpm"],
                     rk_n=pr["steps_per_cycle"], ab_n=pa["steps_per_cycle"], ab_ms=ab["cpu_ms"],
                     ab_rhs=ab["rhs_per_cycle"], ab_err=ab["error_rpm"], method=d["method"],
                     prk_ms=pr["cpu_ms"], prk_ce=pr["cycle_equivalents"], prk_est=pr["error_estimate_rpm"],
                     prk_err=pr["true_error_rpm"], pab_ms=pa["cpu_ms"], pab_ce=pa["cycle_equivalents"],
                     pab_est=pa["error_estimate_rpm"], pab_err=pa["true_error_rpm"],
                     bdf_ms=bdf["cpu_ms"], bdf_rhs=bdf["rhs_per_cycle"], peer_ms=pcpu, peer=pname,
                     peer_rhs=best.get("rhs_calls"), peer_err=best.get("max_abs_dspeed_rpm", best.get("dmax")),
                     pss_ms=d["cpu_ms"], pss_ce=d["cycle_equivalents"], pss_bdf_ms=b["cpu_ms"],
                     rhs_fast=cpp["rhs_us_fast"], rhs_ref=cpp["rhs_us_reference"], peer_rhs_us=peer["rhs_us"],
                     transient=tr))
f = lambda x, s: "-" if x is None else format(x, s)
print("\nper cycle (CPU, best of repeats; peer = its fastest run within 0.01 rpm of the rtol-1e-12 trace):")
print(f"{'case':12s} {'rpm':>5s} {'RK4 n':>6s} {'RK4 ms':>7s} {'RK4 RHS':>8s} {'RK4 err':>8s} "
      f"{'ABM4 n':>6s} {'ABM4 ms':>7s} {'ABM4 RHS':>8s} {'ABM4 err':>8s} {'BDF ms':>7s} {'BDF RHS':>8s} "
      f"{'peer ms':>8s} {'peer RHS':>8s} {'peer err':>8s} {'peer/RK4':>9s} {'peer/ABM4':>9s} {'peer/BDF':>9s}  peer method")
for r in rows:
    print(f"{r['case']:12s} {r['rpm']:5.0f} {r['rk_n']:6d} {f(r['rk_ms'], '7.3f')} {f(r['rk_rhs'], '8.0f')} {f(r['rk_err'], '8.1e')} "
          f"{r['ab_n']:6d} {r['ab_ms']:7.3f} {r['ab_rhs']:8.0f} {r['ab_err']:8.1e} "
          f"{r['bdf_ms']:7.2f} {r['bdf_rhs']:8.0f} {r['peer_ms']:8.1f} {f(r['peer_rhs'], '8')} {f(r['peer_err'], '8.1e')} "
          f"{f(r['rk_ms'] and r['peer_ms'] / r['rk_ms'], '8.0f')}x {r['peer_ms'] / r['ab_ms']:8.0f}x "
          f"{r['peer_ms'] / r['bdf_ms']:8.0f}x  {r['peer']}")
print("\nperiodic solve, RK4 and ABM4 by name (each certified to trace_tol_rpm), against the rtol-1e-12 reference:")
print(f"{'case':12s} {'RK4 PSS ms':>10s} {'cyc-eq':>6s} {'estimate':>9s} {'true err':>9s} "
      f"{'ABM4 PSS ms':>11s} {'cyc-eq':>6s} {'estimate':>9s} {'true err':>9s} {'RK4/ABM4':>8s}")
for r in rows:
    print(f"{r['case']:12s} {r['prk_ms']:10.2f} {r['prk_ce']:6.1f} {r['prk_est']:9.1e} {r['prk_err']:9.1e} "
          f"{r['pab_ms']:11.2f} {r['pab_ce']:6.1f} {r['pab_est']:9.1e} {r['pab_err']:9.1e} {r['prk_ms'] / r['pab_ms']:7.2f}x")
print("\nperiodic solve (default method: " + ", ".join(sorted({r['method'] for r in rows})) + ") and its accuracy against the rtol-1e-12 reference:")
print(f"{'case':12s} {'|lam|/rad':>9s} {'estimate':>9s} {'true err':>9s} {'BDF 1e-8 err':>12s} {'PSS ms':>7s} {'cyc-eq':>6s} "
      f"{'BDF PSS ms':>10s} {'transient cyc':>13s} {'peer transient ms':>17s} {'ratio':>7s}")
for r in rows:
    pt = r["transient"] and r["transient"] * r["peer_ms"]
    print(f"{r['case']:12s} {r['lam']:9.1f} {r['est']:9.1e} {r['err']:9.1e} {r['bdf_err']:12.1e} {r['pss_ms']:7.1f} {r['pss_ce']:6.1f} "
          f"{r['pss_bdf_ms']:10.1f} {f(r['transient'], '13d')} {f(pt, '17.0f')} {f(pt and pt / r['pss_ms'], '6.0f')}x")
print("\nright-hand side (CPU per call, over the reference cycle's states):")
for r in rows:
    print(f"{r['case']:12s} fast {r['rhs_fast']:.3f} us, reference path {r['rhs_ref']:.3f} us, peer {r['peer_rhs_us']:.1f} us; "
          f"RK4 cycle / (RHS calls x fast RHS) = {f(r['rk_ms'] and r['rk_ms'] * 1e3 / (r['rk_rhs'] * r['rhs_fast']), '.2f')}")
PY
