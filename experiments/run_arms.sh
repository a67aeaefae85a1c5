#!/usr/bin/env bash
# Several `python -m t2vla_jax.train` runs side by side on one machine (one GPU shared, or CPU cores),
# one per line of ARMS_FILE: "NAME KEY=VALUE ..." (overrides; `--config FILE` may come first). Each run
# writes ROOT/NAME/; its console goes to ROOT/NAME/stdout.log. With $OUT set (the device tool), every
# run folder without its checkpoints is packed into $OUT/arms.tgz every 30 s and at the end, so a call
# cut short still returns what was done; the last evaluation line of every arm is printed last.
#
#   experiments/run_arms.sh ROOT TIMEOUT_S ARMS_FILE [KEY=VALUE ...]
# (the trailing overrides go to every arm, before the arm's own, so an arm's line overrides them)
set -u
root=$1; budget=$2; arms=$3; shift 3
common=("$@")
n=$(grep -cv '^\s*\(#\|$\)' "$arms")
export XLA_PYTHON_CLIENT_PREALLOCATE=${XLA_PYTHON_CLIENT_PREALLOCATE:-false}
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-$(python3 -c "print(round(min(0.9, 0.9 / $n), 3))")}
mkdir -p "$root"
pack() {
  [[ -n ${OUT:-} ]] || return 0
  tar czf "$OUT/arms.tgz.tmp" --exclude=checkpoints --exclude=tb -C "$(dirname "$root")" "$(basename "$root")" 2>/dev/null \
    && mv "$OUT/arms.tgz.tmp" "$OUT/arms.tgz"
}
( while true; do sleep 30; pack; done ) &
packer=$!
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name --format=csv,noheader > "$root/card.txt"
pids=()
while read -r name args; do
  [[ -z $name || $name == \#* ]] && continue
  mkdir -p "$root/$name"
  # shellcheck disable=SC2086  (the arm's overrides are split on purpose)
  timeout "$budget" python3 -m t2vla_jax.train "${common[@]}" $args run_dir="$root/$name" progress=false \
    > "$root/$name/stdout.log" 2>&1 &
  pids+=($!)
done < "$arms"
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=1; done
kill $packer 2>/dev/null
pack
for d in "$root"/*/; do
  echo "== $(basename "$d"): $(grep -h '^\[eval\]' "$d/stdout.log" | tail -1)"
done
exit $rc
