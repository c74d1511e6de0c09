#!/usr/bin/env bash
# Issue 6: phase-2 variants side by side on one GPU, each a new run, from a phase-1 policy (INIT, default the
# shipped assets/policies/plm_phase1_cpu.pt), for TRAIN_S seconds, WORLDS worlds each (default 1024: several runs of
# 1,024 worlds keep an H100/H200 busier than one of 2,048, whose step leaves it partly idle). Each run lives in
# ${RUNS:-/tmp/decplm-ab}/NAME (kept on a warm machine: a later call with the same names resumes them) and comes
# back as $OUT/NAME.tgz (pack.sh, without periodic checkpoints). A summary table per run goes to $OUT/phase2_ab.md
# (TAGS: which scalars, comma-separated; the default's are logged in every phase).
# CONFIGS="name=path[=INIT] ..." picks the variants (default: the four below, two from INIT and two from a fresh policy:
# INIT none).
# The low level: a run from a fresh policy walks on the shipped one (assets/policies/locomotion.pt, stage 5: its
# zero action lifts as stage 2's did, 0.78 of 59 lift checks against 0.79 of 61, and ten robots of it do not tread
# on each other's feet), a warm start on the one its INIT checkpoint bundles; LOW_LEVEL=FILE gives every run FILE.
# CONTINUE=CHECKPOINT seeds each config's run that is not on this machine from a resumable checkpoint carried
# to it (a run's last.pt, or the copy decplm export --checkpoint writes without --weights-only; seed_run.py) and
# resumes it: a later session goes on without the run's tarball. INIT_NOISE=config starts a warm start's exploration
# noise at its config's init_noise_std instead of the noise the INIT checkpoint ended with (decplm train plm --init-noise).
# VARIANT picks the variant of every run (default const+,cf+; e.g. VARIANT=const+,cf_init).
set -uo pipefail
python3 "$(dirname "$0")/check_deps.py" || exit 1  # a package left out of the staging stops the job here
here=$(dirname "$0")
runs=${RUNS:-/tmp/decplm-ab}
init=${INIT:-assets/policies/plm_phase1_cpu.pt}
c=$here/configs
configs=${CONFIGS:-"default=$c/plm_gpu_phase2.json ref=$c/plm_gpu_phase2_ref.json ik_scratch=$c/plm_gpu_phase2_ik.json=none ik_nolag=$c/plm_gpu_phase2_ik_nolag.json=none"}
mkdir -p "$runs"
for pair in $configs; do
  name=${pair%%=*}; rest=${pair#*=}; config=${rest%%=*}; run=$runs/$name
  from=$init; [ "$rest" != "$config" ] && from=${rest#*=}  # name=config=INIT (none: a fresh policy)
  start=(--worlds "${WORLDS:-1024}")
  if [ -n "${LOW_LEVEL:-}" ]; then start+=(--low-level "$LOW_LEVEL")
  elif [ "$from" = none ]; then start+=(--low-level assets/policies/locomotion.pt); fi
  [ "$from" != none ] && start+=(--init "$from" --init-noise "${INIT_NOISE:-checkpoint}")
  [ -n "${CONTINUE:-}" ] && { python "$here/seed_run.py" "$CONTINUE" "$run" || exit 1; }
  [ -f "$run/checkpoints/last.pt" ] && start=(--resume "$run")
  DECPLM_PLM_CONFIG=$config timeout -s TERM "${TRAIN_S:-480}" python -m decplm train plm --variant "${VARIANT:-const+,cf+}" --robots 2 \
    --phase auto --iterations 6000 --device "${DEVICE:-cuda}" --out "$run" "${start[@]}" > "$runs/$name.log" 2>&1 &
done
wait
for pair in $configs; do
  name=${pair%%=*}; run=$runs/$name
  tr '\r' '\n' < "$runs/$name.log" | grep -v '^\s*$\|^Module \|iterations limit\|warn_overflow' | tail -3
  { echo "## $name"; echo; python -m decplm plot table "$run" --every 50 \
      --tags "${TAGS:-curriculum/phase,curriculum/pinch_contact_share,curriculum/lift_success_share,episode/payload_dropped,charts/action_std,reward/linear_velocity_tracking}" 2>&1 | tail -20; echo; } >> "$OUT/phase2_ab.md"
  bash "$here/pack.sh" "$run" "$name"
done
ls -la "$OUT"
