#!/bin/bash
# Decoding rules of the base and of each arm's epoch-10 checkpoint, on the pair's selection states (100 episodes).
cd /tmp/arms_gfc
common="--base bases/goal_discrete_full --inits 50 --tasks blue_block_on_plate green_cube_in_basket --temperatures 0.5 1.0 --decodes argmax mean"
mkdir -p probe
( python3 -m experiments.sampling_gap $common --out probe/base.json > probe/base.log 2>&1
  python3 -m experiments.sampling_gap $common --checkpoint runs/gfc/cpu_gf_random_s0:10 --out probe/random.json > probe/random.log 2>&1 ) &
( python3 -m experiments.sampling_gap $common --checkpoint runs/gfc/cpu_gf_t2vla_s0:10 --out probe/t2vla.json > probe/t2vla.log 2>&1
  python3 -m experiments.sampling_gap $common --checkpoint runs/gfc/cpu_gf_t2vla_ln_s0:10 --out probe/t2vla_ln.json > probe/t2vla_ln.log 2>&1 ) &
wait
