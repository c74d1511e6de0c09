#!/usr/bin/env bash
# GPU run for issue 6: train (or resume) the const+,cf+ team for TRAIN_S seconds with the frozen low level.
# The run directory lives in /tmp (kept on a warm machine); a tarball of it
# (without the periodic checkpoints) goes to $OUT. LOW_LEVEL defaults to the policy loco.sh just trained, else the shipped one.
set -uo pipefail
python3 "$(dirname "$0")/check_deps.py" || exit 1  # a package left out of the staging stops the job here
run=${RUNS:-/tmp/decplm-runs}/plm
low=${LOW_LEVEL:-${RUNS:-/tmp/decplm-runs}/loco/checkpoints/last.pt}
[ -f "$low" ] || low=assets/policies/locomotion.pt
# FROM_TGZ=PATH continues a run of an earlier session: the plm_run.tgz it left in $OUT, carried back to this machine
# (run with `carry` naming it, e.g. runs_carry/, ignored by git); it is unpacked only where no run is here yet.
if [ -n "${FROM_TGZ:-}" ] && [ ! -f "$run/checkpoints/last.pt" ]; then
  mkdir -p "$run" && tar -C "$run" -xzf "$FROM_TGZ" || exit 1
fi
# INIT=CHECKPOINT warm-starts a new run's networks from another run (e.g. a CPU phase-1 run carried in runs_carry/).
# A resumed run keeps the low level its checkpoints carry; a new one takes $low.
start=(--low-level "$low" --worlds "${WORLDS:-2048}")
[ -n "${INIT:-}" ] && start+=(--init "$INIT")
[ -f "$run/checkpoints/last.pt" ] && start=(--resume "$run")
timeout -s TERM "${TRAIN_S:-480}" python -m decplm train plm --variant "${VARIANT:-const+,cf+}" --robots 2 --phase auto \
  --iterations "${ITERATIONS:-6000}" --device "${DEVICE:-cuda}" --out "$run" "${start[@]}" \
  2>&1 | tr '\r' '\n' | grep -v '^\s*$\|^Module ' | grep -v 'iterations limit\|warn_overflow' | awk 'NR%25==1' | tail -30
bash "$(dirname "$0")/pack.sh" "$run" plm_run "${KEEP_EVERY:-0}"
ls -la "$OUT"
