#!/usr/bin/env bash
# One 100-epoch spatial run from the discrete full-demo base, T²VLA or the env_success oracle, as in
# docs/RESULTS.md: scripts/gpu/ttrl_spatial.sh t2vla|oracle BASE [overrides...]
# TTRL_TIMEOUT_S caps the run (its tarball is still written). Writes runs/ttrl_<mode>/ and, when $OUT is set, a tarball of it without checkpoints.
set -u
mode=$1; base=$2; shift 2
case $mode in
  t2vla) cfg=configs/spatial_discrete.yaml ;;
  oracle) cfg=configs/oracle_env_success.yaml ;;
  *) echo "mode must be t2vla or oracle" >&2; exit 2 ;;
esac
run=runs/ttrl_$mode
mkdir -p runs
timeout "${TTRL_TIMEOUT_S:-1000000}" python3 -m t2vla_jax.train --config $cfg run_dir=$run ttrl.base=$base ttrl.epochs=100 eval.every=20 \
  progress=false "$@" 2>&1 | grep -v "import warp\|import mujoco_warp" | tee -a runs/ttrl_$mode.log
rc=${PIPESTATUS[0]}
if [ -n "${OUT:-}" ]; then
  cp runs/ttrl_$mode.log $run/ 2>/dev/null
  tar czf $OUT/ttrl_$mode.tgz --exclude=checkpoints $run
fi
exit $rc
