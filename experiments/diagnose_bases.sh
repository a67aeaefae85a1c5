#!/usr/bin/env bash
# `python -m t2vla_jax.diagnose` on several bases side by side, one line of LIST per run:
# "NAME KEY=VALUE ..." (config overrides; the run's diagnose flags come from DIAG_FLAGS). Each writes
# ROOT/NAME/ (diagnose.json, diagnose.png, rollouts_T*.npz; console in stdout.log); with $OUT set (the
# device tool) ROOT is packed into $OUT/diagnose.tgz at the end.
#
#   DIAG_FLAGS="--batches 4 --temperatures 0.7,1.0,1.6" experiments/diagnose_bases.sh ROOT TIMEOUT_S LIST
set -u
root=$1; budget=$2; list=$3
n=$(grep -cv '^\s*\(#\|$\)' "$list")
export XLA_PYTHON_CLIENT_PREALLOCATE=${XLA_PYTHON_CLIENT_PREALLOCATE:-false}
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-$(python3 -c "print(round(min(0.9, 0.9 / $n), 3))")}
mkdir -p "$root"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name --format=csv,noheader > "$root/card.txt"
pids=()
while read -r name args; do
  [[ -z $name || $name == \#* ]] && continue
  mkdir -p "$root/$name"
  # shellcheck disable=SC2086  (the overrides and flags are split on purpose)
  timeout "$budget" python3 -m t2vla_jax.diagnose ${DIAG_FLAGS:-} --out "$root/$name" $args \
    run_dir="$root/$name" > "$root/$name/stdout.log" 2>&1 &
  pids+=($!)
done < "$list"
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=1; done
[[ -n ${OUT:-} ]] && tar czf "$OUT/diagnose.tgz" --exclude='*.npz' -C "$(dirname "$root")" "$(basename "$root")"
[[ -n ${OUT:-} ]] && tar czf "$OUT/diagnose_rollouts.tgz" -C "$(dirname "$root")" "$(basename "$root")" 2>/dev/null
for d in "$root"/*/; do
  echo "== $(basename "$d")"; grep -h '^\[diagnose\] T' "$d/stdout.log" | grep -v batch
done
exit $rc
