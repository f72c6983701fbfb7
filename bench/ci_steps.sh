#!/usr/bin/env bash
# Where CI's time goes: a fresh clone of REV (of this repository) into DIR, then `.ci/run` with
# the seconds since the start in front of every line (the `==>` lines are the steps).
# Usage: bench/ci_steps.sh REV DIR > log   (BENCHMARKS.md, "The test command")
set -uo pipefail
[ $# -eq 2 ] || { echo "usage: $0 REV DIR" >&2; exit 2; }
repo=$(cd "$(dirname "$0")/.." && pwd)
rev=$1
dir=$2
# DIR is deleted first, but only if this script made it (its marker), never another tree.
if [ -e "$dir" ] && [ ! -e "$dir/.ci_steps" ]; then
  echo "$dir exists and was not made by $0: give a new directory" >&2
  exit 2
fi
rm -rf "$dir" && git clone -q "$repo" "$dir" && touch "$dir/.ci_steps" && cd "$dir" &&
  git checkout -q "$rev" || exit 1
# bash's SECONDS counts from this reset, in the reading loop too (no `date` per line).
SECONDS=0
CI=true bash .ci/run 2>&1 | while IFS= read -r line; do echo "$SECONDS $line"; done
status=${PIPESTATUS[0]}
echo "$SECONDS exit status $status"
exit "$status"
