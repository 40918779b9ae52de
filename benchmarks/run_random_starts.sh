#!/usr/bin/env bash
# make bench-starts: N fits from random starts (benchmarks/random_starts.py), results in
# BUILD/random_starts/ (resumable: a rerun continues where it stopped). Fails on any crash or hang.
# usage: benchmarks/run_random_starts.sh BUILD N [JOBS]
set -euo pipefail
cd "$(dirname "$0")/.."
build="${1:-build}"; n="${2:-500}"; jobs="${3:-1}"
python3 benchmarks/random_starts.py "$build/flywheel" "$n" "$build/random_starts" --jobs "$jobs" --cpu 300
