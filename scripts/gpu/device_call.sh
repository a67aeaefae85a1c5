#!/usr/bin/env bash
# One device-tool call of calibration variants, with what comes back arranged for the tool's limits (at most
# 8 files of at most 16 MiB under $OUT): every variant's logs, curves and tables in one tarball refreshed
# every 20 s (so a call cut by its time limit still returns them), and the call's best base of each regime
# (inside its band, else the closest; scripts/gpu/pick_base.py) in one tarball split into 4 MB parts.
#
#   scripts/gpu/device_call.sh RUN_ROOT BUDGET_S SPEC_FILE      (writes $OUT/logs.tgz, $OUT/best.tgz.part_*)
#
# Reassemble the base here: cat best.tgz.part_* | tar xz   (md5 in $OUT/best.md5).
set -u
root=$1; budget=$2; spec=$3
mkdir -p "$root"
pack_logs() { tar czf "$OUT/logs.tgz.tmp" --exclude=params -C "$(dirname "$root")" "$(basename "$root")" 2>/dev/null \
  && mv "$OUT/logs.tgz.tmp" "$OUT/logs.tgz"; }
( while true; do sleep 20; pack_logs; done ) &
packer=$!
nvidia-smi --query-gpu=name --format=csv,noheader | tee "$root/card.txt"
scripts/gpu/calibrate_variants.sh "$root" "$budget" "$spec"
rc=$?
kill $packer 2>/dev/null
pack_logs
best=()
for regime in discrete_full flow_fewshot discrete_1shot; do
  cands=$(ls -d "$root"/*/*_"$regime" 2>/dev/null)
  [[ -n $cands ]] && best+=("$(python3 scripts/gpu/pick_base.py $cands 2>>"$root/pick.log")")
done
if (( ${#best[@]} )); then
  # each as VARIANT/SUITE_REGIME, so that the variants' names come back with them
  tar cz -C "$root" $(for b in "${best[@]}"; do echo "${b#"$root"/}"; done) | split -b 4000000 - "$OUT/best.tgz.part_"
  cat "$OUT"/best.tgz.part_* | md5sum > "$OUT/best.md5"
  printf 'best: %s\n' "${best[@]}" | tee -a "$OUT/best.md5"
fi
pack_logs
grep -h "steps, success" "$root"/*/calibration.log | tail -40
exit $rc
