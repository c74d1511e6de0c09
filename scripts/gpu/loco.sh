#!/usr/bin/env bash
# GPU run for issue 5: train (or resume) the locomotion policy for TRAIN_S seconds, then evaluate it.
# The run directory lives in /tmp (it survives between calls on a warm machine); a tarball goes to $OUT.
set -uo pipefail
python3 "$(dirname "$0")/check_deps.py" || exit 1  # a package left out of the staging stops the job here
run=${RUNS:-/tmp/decplm-runs}/loco
# WARM_START=CHECKPOINT starts a new run from a checkpoint of the same task (its weights, optimizer, normalizer and
# iteration count), e.g. the CPU-trained stage of assets/policies/locomotion.pt; the env config is then the defaults
# (the full task) merged with DECPLM_LOCOMOTION_CONFIG.
if [ -n "${WARM_START:-}" ] && [ ! -f "$run/checkpoints/last.pt" ]; then
  mkdir -p "$run/checkpoints" && cp "$WARM_START" "$run/checkpoints/last.pt"
fi
# FROM_TGZ=PATH continues a run of an earlier session: the loco_run.tgz it left in $OUT, carried back to this machine
# (run with `carry` naming it, e.g. runs_carry/, ignored by git); it is unpacked only where no run is here yet.
if [ -n "${FROM_TGZ:-}" ] && [ ! -f "$run/checkpoints/last.pt" ]; then
  mkdir -p "$run" && tar -C "$run" -xzf "$FROM_TGZ" || exit 1
fi
resume=(); [ -f "$run/checkpoints/last.pt" ] && resume=(--resume "$run")
# SIGTERM: the trainer finishes its iteration, saves and returns.
timeout -s TERM "${TRAIN_S:-420}" python -m decplm train locomotion --device "${DEVICE:-cuda}" --worlds "${WORLDS:-4096}" \
  --iterations "${ITERATIONS:-20000}" --out "$run" "${resume[@]}" 2>&1 | tr '\r' '\n' | grep -v '^\s*$\|^Module ' | awk 'NR%20==1' | tail -30
timeout "${EVAL_S:-120}" python -m decplm eval locomotion --policy "$run/checkpoints/last.pt" --device "${DEVICE:-cuda}" \
  --episodes "${EPISODES:-500}" --json "$OUT/loco_eval.json" 2>&1 | tail -20
# loco_run.tgz: the run without its periodic checkpoints; loco_run_ckpts.tgz: every KEEP_EVERY-th of them (default
# 250, ~2.9 MB each), for evaluating the learning curve later. Either is split where over 15 MiB (pack.sh).
bash "$(dirname "$0")/pack.sh" "$run" loco_run "${KEEP_EVERY:-250}"
ls -la "$OUT"
