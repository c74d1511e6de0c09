#!/usr/bin/env bash
# GPU run for issue 7: the paper's sweeps for a trained policy (resumable: run again until no job is left).
# NAME labels the variant (default const+,cf+); POLICY=reference NAME=reference SWEEP_ARGS="--low-level
# assets/policies/plm_phase1_cpu.pt" sweeps the IK reference's zero action, the baseline a trained team must beat, on the
# low level the trained high level walks on (no SWEEP_ARGS: the default stage-5 locomotion.pt; give it another RUNS,
# a sweep CSV never mixes low levels). Two sweeps run side by side in one call with their own RUNS and PACK (the name
# of the tarball in $OUT, default sweep).
set -uo pipefail
python3 "$(dirname "$0")/check_deps.py" || exit 1  # a package left out of the staging stops the job here
policy=${POLICY:-${RUNS:-/tmp/decplm-runs}/plm/checkpoints/last.pt}
mkdir -p ${RUNS:-/tmp/decplm-runs}/sweep
timeout -s TERM "${SWEEP_S:-540}" python -m decplm sweep --policy "${NAME:-const+,cf+}=$policy" --episodes "${EPISODES:-500}" \
  --worlds "${SWEEP_WORLDS:-500}" ${SWEEP_ARGS:-} --device "${DEVICE:-cuda}" --out ${RUNS:-/tmp/decplm-runs}/sweep 2>&1 | tr '\r' '\n' | grep -v '^\s*$\|^Module ' | tail -30
bash "$(dirname "$0")/pack.sh" "${RUNS:-/tmp/decplm-runs}/sweep" "${PACK:-sweep}"
