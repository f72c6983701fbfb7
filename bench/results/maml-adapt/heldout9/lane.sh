#!/bin/bash
# usage: lane.sh LANE "S1 S2" 'TOML' — the candidate (MAML + random), then the default (MAML only), same seeds
# The record of what ran (its paths are this VM's). The same runs from the repository, on a
# pipeline directory OUT with meta/ and surrogate/ (round 6's here):
#   REUSE=1 SEEDS="S1 S2" ADAPT='TOML' bench/maml_acceptance.sh OUT 100
#   REUSE=1 SEEDS="S1 S2" RANDOM_INIT=0 bench/maml_acceptance.sh OUT2 100
cd /work/exp/it12/fresh
lane=$1; seeds=$2; toml=$3
rm -rf d$lane; mkdir -p d$lane; cp /work/exp/acc6/meta/policy.json /work/exp/acc6/meta/policy.safetensors d$lane/
H=/work/target-avx2/release/examples/maml_heldout
for s in $seeds; do
  $H dir=d$lane dynamics=/work/exp/acc6/surrogate iterations=100 updates=100 tasks=20 random=1 paper=0 heldout_seed=$s adapt="$toml" > heldout-cand-$s.log 2>&1
done
for s in $seeds; do
  $H dir=d$lane dynamics=/work/exp/acc6/surrogate iterations=100 updates=100 tasks=20 random=0 paper=0 heldout_seed=$s > heldout-default-$s.log 2>&1
done
echo done > lane$lane.done
