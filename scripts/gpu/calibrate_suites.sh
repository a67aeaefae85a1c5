#!/usr/bin/env bash
# Calibrate base policies for several suites at once on one GPU: one `python -m t2vla_jax.calibrate`
# process per job, run side by side (each compiles on its own CPU cores and takes its own slice of GPU
# memory), each stopping new work after BUDGET_S seconds. A job is "suite[:regime,regime...]".
#
#   scripts/gpu/calibrate_suites.sh OUT_ROOT BUDGET_S "job ..." [calibrate args...]
#   scripts/gpu/calibrate_suites.sh runs/calib 480 "spatial:discrete_full object goal long" --speed-min 0.9
#
# Each job writes OUT_ROOT/<job, with ':' and ',' as '_'>/ (bases, calibration.log, bases.json, stdout.log),
# so two jobs of one suite (e.g. "object:flow_fewshot object:discrete_1shot") do not share a folder.
set -u
root=$1; budget=$2; jobs=$3; shift 3
n=$(wc -w <<< "$jobs")
# Memory is taken on demand, capped per process: with preallocation, seven processes at 0.15 of an H100
# (12 GB each) ran out of memory where five on demand under a 0.3 cap did not (docs/RESULTS.md).
export XLA_PYTHON_CLIENT_PREALLOCATE=${XLA_PYTHON_CLIENT_PREALLOCATE:-false}
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-$(python3 -c "print(round(min(0.9, 1.5 / $n), 3))")}
pids=()
for job in $jobs; do
  suite=${job%%:*}
  regimes=()
  [[ $job == *:* ]] && regimes=(--regimes ${job#*:}) && regimes=(${regimes[@]//,/ })
  out=$root/${job//[:,]/_}
  mkdir -p "$out"
  python3 -m t2vla_jax.calibrate --suites "$suite" "${regimes[@]}" --out "$out" --budget-s "$budget" "$@" \
    > "$out/stdout.log" 2>&1 &
  pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=1; done
exit $rc
