#!/usr/bin/env bash
# Compares every find_package / find_program in the CMake files with the Debian install
# lists of the Makefile (DEBS, FUZZ_DEBS). Fails naming what is missing: a package the
# build needs but the install list lacks goes unnoticed wherever it is already installed.
set -euo pipefail
root="${1:-$(dirname "$0")/..}"
mk="$root/Makefile"
# The install lists, continuation lines joined.
lists=$(sed -e ':a' -e '/\\$/N; s/\\\n//; ta' "$mk" | awk -F':=' '/^(DEBS|FUZZ_DEBS)[[:space:]]*:=/ {print $2}')
[ -n "$lists" ] || { echo "check_deps: no DEBS list in $mk" >&2; exit 1; }
# CMake name -> Debian package.
declare -A deb=(
  [Eigen3]=libeigen3-dev [Ceres]=libceres-dev [SUNDIALS]=libsundials-dev
  [nlohmann_json]=nlohmann-json3-dev [GTest]=libgtest-dev [benchmark]=libbenchmark-dev
  [clang]=clang [clang++]=clang [python3]=python3-numpy [MPI]=libopenmpi-dev
)
fail=0
names=$(cat "$root"/CMakeLists.txt $(find "$root" -name '*.cmake' -not -path '*/build*' 2>/dev/null) |
        grep -oE 'find_(package|program)\([[:space:]]*[A-Za-z0-9_+.-]+([[:space:]]+NAMES[[:space:]]+[A-Za-z0-9_+.-]+)?' |
        sed -E 's/find_(package|program)\([[:space:]]*//; s/.*NAMES[[:space:]]+//' | sort -u)
count=0
for n in $names; do
  count=$((count + 1))
  p="${deb[$n]:-}"
  if [ -z "$p" ]; then
    echo "check_deps: find_package/find_program($n) has no Debian package in tests/check_deps.sh's map" >&2
    fail=1
  elif ! grep -qw -- "$p" <<<"$lists"; then
    echo "check_deps: $n needs Debian package $p, which the Makefile's DEBS/FUZZ_DEBS lack" >&2
    fail=1
  fi
done
# The tools the build itself runs.
for p in cmake g++ make; do
  grep -qw -- "$p" <<<"$lists" || { echo "check_deps: DEBS lacks $p" >&2; fail=1; }
done
[ "$count" -gt 0 ] || { echo "check_deps: found no find_package in CMakeLists.txt" >&2; exit 1; }
[ $fail -eq 0 ] && echo "check_deps: $count CMake dependencies, all in the install lists"
exit $fail
