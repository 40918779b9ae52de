#!/usr/bin/env bash
# Runs the sanitized CLI (BUILD/flywheel from `make sanitize`'s build) over the README's
# commands and a set of bad inputs; fails on any AddressSanitizer / UBSan report, or an
# exit status other than the documented 0-3. A quick check when the whole suite under
# the sanitizers is too slow. usage: fuzz/sanitized_cli_smoke.sh BUILD
set -uo pipefail
cd "$(dirname "$0")/.."
fw="$1/flywheel"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
export ASAN_OPTIONS=detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1
fail=0; n=0
run() {  # expected-exit command...
  local want="$1"; shift
  n=$((n + 1))
  "$fw" "$@" > "$tmp/out" 2> "$tmp/err"
  local rc=$?
  if grep -qE "AddressSanitizer|LeakSanitizer|runtime error:" "$tmp/err"; then
    echo "SANITIZER: flywheel $*"; head -30 "$tmp/err"; fail=1
  elif [ "$rc" -ne "$want" ]; then
    echo "EXIT $rc (expected $want): flywheel $*"; tail -3 "$tmp/err"; fail=1
  fi
}
printf '%s' "$(printf '[%.0s' $(seq 1 5000))" > "$tmp/deep.json"
printf '{"rtol": 1e-8, "rtol": 1e-6}' > "$tmp/dup.json"
printf '{"rtol": 1e400}' > "$tmp/huge.json"
run 0 simulate configs/d12_simple.json --step-deg 30 --out "$tmp/sim"
run 2 simulate configs/d12_simple.json --out "$tmp/sim"
run 0 modal configs/d12_simple.json --out "$tmp/modes.json"
run 0 modal configs/d12_truck_moa.json
run 0 orders "$tmp/sim.csv" --max-order 5
run 0 print-config configs/d12_simple.json --json
run 0 import datasets/d12_simple_truth/raw/1500rpm_100pct.json --engine configs/d12_simple.json --out "$tmp/p.json"
run 0 fit tests/data/fit_small_truth.json --quiet --out "$tmp/fit"
run 0 check tests/data/check_small_truth.json --quiet --junit "$tmp/j.xml"
run 0 sensitivity configs/d12_simple.json --params 'element.*.stiffness' --max-order 6
run 0 synth configs/synth/d12_simple_truth.json --quiet --out "$tmp/camp"
run 2 synth configs/synth/d12_simple_truth.json --out .
run 2 modal "$tmp/deep.json"
run 2 simulate configs/d12_simple.json --solver "$tmp/dup.json"
run 2 simulate configs/d12_simple.json --solver "$tmp/huge.json"
run 2 import datasets/d12_simple_truth/raw/1500rpm_100pct.json --engine configs/d12_simple.json --step-deg 0 --out "$tmp/q.json"
run 2 fit tests/data/fit_small_truth.json --out /proc/x
run 2 spacing datasets/d12_simple_truth/raw/1500rpm_100pct.json --engine configs/d12_simple.json --out "$tmp/s.json"
echo "sanitized CLI smoke: $n commands, $([ $fail -eq 0 ] && echo clean || echo FAILED)"
exit $fail
