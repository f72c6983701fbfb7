#!/usr/bin/env bash
# The acceptance run of issue "Adaptation in ≤ 10 updates" (bench/results/maml-adapt.md): the
# whole default pipeline from the CLI, timed, then adaptation on 80 held-out reachable targets
# (four seeds never used while choosing settings) from the meta-policy and from random
# initialisations, pooled by bench/maml_heldout_pool.py.
#
#   bench/maml_acceptance.sh OUT_DIR [UPDATES]
#
# SEEDS="S1 S2 …" draws the held-out targets from other seeds (default: the four of rounds 1
# and 2, 131301–131304); REUSE=1 skips the pipeline when OUT_DIR already holds its surrogate
# and checkpoint (a second set of seeds on the same pipeline). ADAPT='TOML' adapts with those
# settings (maml_heldout's adapt=, e.g. a candidate on a fresh set); RANDOM_INIT=0 adapts from
# the meta-policy only (the default adaptation paired with a candidate on the same targets).
#
# Needs `cargo build --release --bin pcm` and
# `cargo build --release -p pcm-maml --example maml_heldout` (in $CARGO_TARGET_DIR if set).
set -euo pipefail
out=${1:?usage: bench/maml_acceptance.sh OUT_DIR [UPDATES]}
updates=${2:-100}
root=$(cd "$(dirname "$0")/.." && pwd)
target=${CARGO_TARGET_DIR:-$root/target}
pcm=$target/release/pcm
heldout=$target/release/examples/maml_heldout
mkdir -p "$out"
cd "$out"
seeds=${SEEDS:-131301 131302 131303 131304}
if [[ ${REUSE:-0} == 1 && -f meta/policy.json && -d surrogate ]]; then
  echo "reusing the pipeline in $out"
else
t0=$(date +%s.%N)
"$pcm" babble --out babble.csv > babble.log 2>&1
t1=$(date +%s.%N)
"$pcm" train-dynamics --data babble.csv --out surrogate > train-dynamics.log 2>&1
t2=$(date +%s.%N)
"$pcm" meta-train --dynamics surrogate --out meta > meta-train.log 2>&1
t3=$(date +%s.%N)
python3 - "$t0" "$t1" "$t2" "$t3" <<'PY' | tee pipeline-time.txt
import sys
t = [float(x) for x in sys.argv[1:]]
print(f"babble {t[1]-t[0]:.1f} s, train-dynamics {t[2]-t[1]:.1f} s, meta-train {t[3]-t[2]:.1f} s, "
      f"pipeline {t[3]-t[0]:.1f} s = {(t[3]-t[0])/60:.2f} min")
PY
fi
iters=$(python3 -c "import json;print(json.load(open('meta/policy.json'))['iteration'])")
logs=()
for seed in $seeds; do
  "$heldout" dir=meta dynamics=surrogate iterations="$iters" updates="$updates" tasks=20 \
    random="${RANDOM_INIT:-1}" paper=0 heldout_seed=$seed ${ADAPT:+adapt="$ADAPT"} \
    > "heldout-$seed.log" 2>&1
  logs+=("heldout-$seed.log")
done
python3 "$root/bench/maml_heldout_pool.py" "${logs[@]}" | tee "pooled-${seeds// /-}.txt"

