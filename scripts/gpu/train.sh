#!/usr/bin/env bash
# One job of a long `decplm train` run under a time limit (a scheduler's wall time): RUN_DIR goes on from its
# checkpoints/last.pt, or, with none there yet, starts with the arguments given.
# decplm stops before TIME_LIMIT seconds (default 3600) from its start, with last.pt saved, and exits 0: submit the
# same command again until the run has its --iterations (`decplm plot curves RUN_DIR` shows how far it is).
#
#   bash scripts/gpu/train.sh locomotion runs/loco --device cuda --worlds 4096 --iterations 20000
#   DECPLM_PLM_CONFIG=configs/high_level/train.json TIME_LIMIT=540 bash scripts/gpu/train.sh plm runs/team \
#     --variant const+,cf+ --robots 2 --phase auto --worlds 4096 --low-level assets/policies/locomotion.pt --device cuda
#
# A resumed job keeps the run's own settings, saved in RUN_DIR (a DECPLM_*_CONFIG set is merged over them again);
# only RESUME_ARGS reach it (e.g. "--iterations 12000" to train on, "--device cuda:1").
set -euo pipefail
usage="usage: [TIME_LIMIT=SECONDS] [RESUME_ARGS=...] train.sh locomotion|plm RUN_DIR [decplm train arguments of a new run]"
kind=${1:?$usage}
run=${2:?$usage}
shift 2
if [ -f "$run/checkpoints/last.pt" ]; then
  # shellcheck disable=SC2086  # RESUME_ARGS is a list of arguments
  set -- --resume "$run" ${RESUME_ARGS:-}
else
  set -- --out "$run" "$@"
fi
exec python -m decplm train "$kind" --time-limit "${TIME_LIMIT:-3600}" "$@"
