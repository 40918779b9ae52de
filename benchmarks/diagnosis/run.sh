#!/usr/bin/env bash
# The blind withheld-effect suite of issue 11 (make bench-diagnosis).
#
#   benchmarks/diagnosis/run.sh [--ci] [--check] [CASE ...]
#
# Per case of benchmarks/diagnosis/cases.json: synthesise the campaign from the case's truth
# (build/bench-diagnosis/<case>/campaign/), diagnose it blind with the simple model
# (`flywheel diagnose`, outputs in <case>/diagnosis/), fit the TRUTH engine to the same campaign
# with the same free set (<case>/truth_fit/: the truth model's own chi2), then summarise every
# case (build/bench-diagnosis/summary.md and summary.json).
#   --ci     only the cases marked "ci": true (one strong effect, one pair, one effect-free,
#            one parameter error)
#   --check  exit 1 unless every case run is classified as its truth says (top-1 class,
#            "none" for effect-free cases): the CI gate
# Environment: BUILD (default build), OUT (default $BUILD/bench-diagnosis).
# Exit: 0 done, 1 --check failed or a case could not be run, 2 flywheel diagnose missing / bad usage.
set -u
cd "$(dirname "$0")/../.."
HERE=benchmarks/diagnosis
BUILD=${BUILD:-build}
OUT=${OUT:-$BUILD/bench-diagnosis}
FW=$BUILD/flywheel
PY=/usr/bin/python3

ci=0; check=0; only=()
for a in "$@"; do
  case "$a" in
    --ci) ci=1 ;;
    --check) check=1 ;;
    -h|--help) sed -n '2,19p' "$0"; exit 0 ;;
    -*) echo "run.sh: unknown option $a" >&2; exit 2 ;;
    *) only+=("$a") ;;
  esac
done

if [ ! -x "$FW" ]; then
  echo "bench-diagnosis: $FW not found: build first (make build)" >&2; exit 2
fi
if ! "$FW" diagnose --help >/dev/null 2>&1 && ! "$FW" --help 2>/dev/null | grep -qE '^ +diagnose '; then
  echo "bench-diagnosis: FAILED: '$FW diagnose' does not exist yet (issue 11); nothing was run." >&2
  echo "  The suite needs the diagnosis command; build a tree that has it and run make bench-diagnosis." >&2
  exit 2
fi

cases=$($PY - "$ci" "${only[@]+"${only[@]}"}" <<'EOF'
import json, sys
ci = sys.argv[1] == "1"
only = sys.argv[2:]
m = json.load(open("benchmarks/diagnosis/cases.json"))
names = [c["name"] for c in m["cases"]]
for o in only:
    if o not in names:
        sys.exit("run.sh: no case %s in cases.json" % o)
for c in m["cases"]:
    if (not only or c["name"] in only) and (not ci or c.get("ci")):
        print(c["name"])
EOF
) || exit 2

mkdir -p "$OUT"
failed=0
n=$(echo "$cases" | wc -w)
i=0
t_all=$(date +%s)
for c in $cases; do
  i=$((i + 1))
  src=$HERE/cases/$c
  dst=$OUT/$c
  rm -rf "$dst"; mkdir -p "$dst"
  t0=$(date +%s%N)
  # 1. The campaign, from the case's truth.
  if ! "$FW" synth "$src/synth.json" --out "$dst/campaign" --quiet >"$dst/synth.log" 2>&1; then
    echo "[$i/$n] $c: synth FAILED (see $dst/synth.log)" >&2; failed=1; continue
  fi
  t1=$(date +%s%N)
  # 2. The blind diagnosis with the simple model.
  "$FW" diagnose "$src/diagnose.json" --campaign "$dst/campaign/campaign.json" --out "$dst/diagnosis" --quiet \
      >"$dst/diagnose.out" 2>"$dst/diagnose.log"
  rc_d=$?
  t2=$(date +%s%N)
  # 3. The truth engine fitted to the same campaign (its own chi2), same free set.
  $PY - "$src/fit_truth.json" "$dst/campaign/campaign.json" "$dst/fit_truth.json" <<'EOF'
import json, os, sys
src, camp, out = sys.argv[1:]
c = json.load(open(src))
c["engine"] = os.path.abspath(os.path.join(os.path.dirname(src), c["engine"]))
c["data"]["campaign"] = os.path.abspath(camp)
c["options"]["progress"] = False
json.dump(c, open(out, "w"), indent=1)
EOF
  "$FW" fit "$dst/fit_truth.json" --out "$dst/truth_fit" >"$dst/truth_fit.log" 2>&1
  rc_t=$?
  t3=$(date +%s%N)
  ms() { echo $(( ($2 - $1) / 1000000 )); }
  printf '{"synth_ms": %d, "diagnose_ms": %d, "truth_fit_ms": %d, "diagnose_rc": %d, "truth_fit_rc": %d}\n' \
    "$(ms $t0 $t1)" "$(ms $t1 $t2)" "$(ms $t2 $t3)" $rc_d $rc_t >"$dst/run.json"
  status="diagnose rc $rc_d, truth fit rc $rc_t"
  [ $rc_d -eq 0 ] && [ $rc_t -eq 0 ] || failed=1
  printf '[%d/%d] %-24s %s  (%d s)\n' $i $n "$c" "$status" $(( ($t3 - $t0) / 1000000000 ))
done
echo "bench-diagnosis: $n cases in $(( $(date +%s) - t_all )) s"

args=(--out "$OUT")
[ $check -eq 1 ] && args+=(--check)
$PY $HERE/summarise.py "${args[@]}" $cases
rc_s=$?
[ $failed -eq 1 ] && { echo "bench-diagnosis: some cases could not be run (see their logs under $OUT)" >&2; exit 1; }
exit $rc_s
