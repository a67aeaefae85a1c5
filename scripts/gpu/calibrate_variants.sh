#!/usr/bin/env bash
# Several calibration variants side by side on one GPU, each its own `python -m t2vla_jax.calibrate`
# process with its own arguments (calibrate_suites.sh gives every job the same ones). A variant is one
# line of SPEC_FILE, "NAME ARGS...", and writes OUT_ROOT/NAME/ (bases, calibration.log, stdout.log).
#
#   scripts/gpu/calibrate_variants.sh OUT_ROOT BUDGET_S SPEC_FILE
#
# e.g. a SPEC_FILE line: "gw --suites goal --regimes discrete_full --wrist-camera --decode mean"
set -u
root=$1; budget=$2; spec=$3
n=$(grep -cv '^\s*\(#\|$\)' "$spec")
# Memory on demand, capped per process (see calibrate_suites.sh).
export XLA_PYTHON_CLIENT_PREALLOCATE=${XLA_PYTHON_CLIENT_PREALLOCATE:-false}
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-$(python3 -c "print(round(min(0.9, 0.9 / $n), 3))")}
pids=()
while read -r name args; do
  [[ -z $name || $name == \#* ]] && continue
  out=$root/$name
  mkdir -p "$out"
  # shellcheck disable=SC2086  (the variant's arguments are split on purpose)
  python3 -m t2vla_jax.calibrate $args --out "$out" --budget-s "$budget" > "$out/stdout.log" 2>&1 &
  pids+=($!)
done < "$spec"
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=1; done
exit $rc
