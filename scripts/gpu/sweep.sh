#!/usr/bin/env bash
# GPU run for issue 7: the paper's sweeps for a trained policy (resumable: run again until no job is left).
set -uo pipefail
policy=${POLICY:-/tmp/decplm-runs/plm/checkpoints/last.pt}
mkdir -p /tmp/decplm-runs/sweep
timeout -s TERM "${SWEEP_S:-540}" python -m decplm sweep --policy "const+,cf+=$policy" --episodes "${EPISODES:-500}" \
  --worlds 500 --device cuda --out /tmp/decplm-runs/sweep 2>&1 | tr '\r' '\n' | grep -v '^\s*$' | tail -30
tar -C /tmp/decplm-runs/sweep -czf "$OUT/sweep.tgz" .
