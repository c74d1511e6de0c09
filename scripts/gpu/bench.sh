#!/usr/bin/env bash
# GPU run for issues 3 and 4: CUDA tests, kernel benchmark, environment benchmark. Writes under $OUT.
# Run on the GPU machine after `source /tmp/decplm-gpu/env.sh`, from the repository root.
set -uo pipefail
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
DECPLM_TEST_DEVICES=cuda timeout "${TEST_S:-150}" python -m pytest -q -p no:cacheprovider -k "cuda" \
  tests/test_kernels_*.py tests/test_plm_env.py 2>&1 | tail -25 | tee "$OUT/cuda_tests.txt"
timeout "${KERNELS_S:-150}" python -m decplm bench kernels --device "${DEVICE:-cuda}" --json "$OUT/kernels_gpu.json" 2>&1 | tail -40
timeout "${ENV_S:-280}" python -m decplm bench env --device "${DEVICE:-cuda}" --worlds "${ENV_WORLDS:-1024,4096,8192,16384}" \
  --json "$OUT/env_gpu.json" 2>&1 | tail -40
ls -la "$OUT"
