#!/usr/bin/env bash
# A session's first GPU command, in the last staging piece after `bash .gpu4/receive.sh && source /tmp/decplm-gpu/env.sh`:
# restore the kernel cache built ahead of time (scripts/gpu/aot_cache.py), issue 4's environment row at 8,192 x 2 with
# the contact capacities sized to the scene (on either card: the H100 was measured only with the old fixed
# capacities, its physics alone then 460,000 robot steps/s, under the 500,000 target), the MLP kernel A/B, then
# issue 6's training for what is left of BUDGET_S seconds (default 540: the call's 600 s less the staging and the
# packing), and last the kernel cache as it stands. Every part writes to $OUT as it ends, so a cut-short call keeps
# what finished. Variables: CACHE (runs_carry/warp_cache_sm90.tgz), LOW_LEVEL, DECPLM_PLM_CONFIG, INIT, ENV_S, MLP_S (the
# MLP A/B's limit, 120 s; 0 skips it), TRAIN=ab (phase2_ab.sh's variants instead of plm.sh).
set -uo pipefail
python3 "$(dirname "$0")/check_deps.py" || exit 1  # a package left out of the staging stops the job here
start=$SECONDS
cache=${CACHE:-runs_carry/warp_cache_sm90.tgz}
[ -f "$cache" ] && bash "$(dirname "$0")/warp_cache.sh" restore "$cache"
gpu=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -n 1)
echo "$gpu" > "$OUT/gpu.txt"
echo "GPU: $gpu"
VARIANTS=sized ENV_S=${ENV_S:-280} bash "$(dirname "$0")/env_ab.sh"
[ "${MLP_S:-120}" -gt 0 ] && timeout "${MLP_S:-120}" python "$(dirname "$0")/mlp_ab.py" 09549c3 cuda 2>&1 | grep -v '^Module ' | tee "$OUT/mlp_ab.txt"
left=$(( ${BUDGET_S:-540} - SECONDS + start ))
if [ "$left" -ge 60 ] && [ "${TRAIN:-plm}" = ab ]; then  # phase-2 variants side by side, from the shipped phase-1 policy
  TRAIN_S=$left bash "$(dirname "$0")/phase2_ab.sh"
elif [ "$left" -ge 60 ]; then  # (timeout 0 would mean no limit at all)
  LOW_LEVEL=${LOW_LEVEL:-assets/policies/locomotion.pt} DECPLM_PLM_CONFIG=${DECPLM_PLM_CONFIG:-scripts/gpu/configs/plm_gpu_short.json} \
    TRAIN_S=$left bash "$(dirname "$0")/plm.sh"
else
  echo "only ${left} s left: no training in this call"
fi
bash "$(dirname "$0")/warp_cache.sh" save
