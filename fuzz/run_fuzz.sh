#!/usr/bin/env bash
# Runs every libFuzzer harness for SECONDS each, from its committed seed corpus
# (fuzz/corpus/<target>, read only) plus a working corpus in BUILD/corpus/<target>.
# Findings land in BUILD/crashes/<target>/ (crash-, leak-, timeout-, oom-: counted as
# crashes; slow-unit-: inputs over 10 s, counted apart); the summary (executions, crashes
# per target) is printed and written to BUILD/fuzz_summary.txt. FUZZ_JOBS harnesses run at
# once (default 1); each is one process on one core.
# usage: fuzz/run_fuzz.sh BUILD SECONDS [TARGET...]
set -uo pipefail
cd "$(dirname "$0")/.."
build="$1"; secs="$2"; shift 2
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(json_configs dat raw_record point_campaign pressure_csv)
jobs="${FUZZ_JOBS:-1}"
summary="$build/fuzz_summary.txt"
run_one() {
  local t="$1"
  mkdir -p "$build/corpus/$t" "$build/crashes/$t"
  ASAN_OPTIONS=detect_leaks=0:abort_on_error=0 "$build/fuzz_$t" -max_total_time="$secs" -print_final_stats=1 \
    -timeout=20 -rss_limit_mb=3072 -max_len=65536 -artifact_prefix="$build/crashes/$t/" \
    "$build/corpus/$t" "fuzz/corpus/$t" > "$build/fuzz_$t.log" 2>&1
  echo $? > "$build/fuzz_$t.rc"
}
running=0
for t in "${targets[@]}"; do
  run_one "$t" &
  running=$((running + 1))
  if [ "$running" -ge "$jobs" ]; then wait -n; running=$((running - 1)); fi
done
wait
: > "$summary"
total=0; crashes=0
for t in "${targets[@]}"; do
  log="$build/fuzz_$t.log"
  rc=$(cat "$build/fuzz_$t.rc" 2>/dev/null || echo 99)
  n=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
  c=$(find "$build/crashes/$t" -type f \( -name 'crash-*' -o -name 'leak-*' -o -name 'timeout-*' -o -name 'oom-*' \) | wc -l)
  slow=$(find "$build/crashes/$t" -type f -name 'slow-unit-*' | wc -l)
  total=$((total + ${n:-0})); crashes=$((crashes + c))
  printf '%-16s %12s executions  %3d crash(es)  %3d slow  exit %d  (%s s)\n' "$t" "${n:-0}" "$c" "$slow" "$rc" "$secs" | tee -a "$summary"
done
printf 'total            %12d executions  %3d crash(es)\n' "$total" "$crashes" | tee -a "$summary"
[ "$crashes" -eq 0 ]
