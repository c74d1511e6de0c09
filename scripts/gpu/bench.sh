#!/usr/bin/env bash
# GPU run for issues 3 and 4, part 1: the kernel benchmark, then the CUDA graph-vs-eager test. Writes under $OUT.
# Run on the GPU machine after `source /tmp/decplm-gpu/env.sh`, from the repository root. Part 2 is env_ab.sh.
set -uo pipefail
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
git rev-parse HEAD 2>/dev/null | tee "$OUT/commit.txt"
timeout "${KERNELS_S:-150}" python -m decplm bench kernels --device "${DEVICE:-cuda}" --worlds "${KERNEL_WORLDS:-4096,16384,1024,256}" \
  --json "$OUT/kernels_gpu.json" 2>&1 | grep -v '^Module ' | tail -40
DECPLM_TEST_DEVICES=cuda timeout "${TEST_S:-200}" python -m pytest -q -p no:cacheprovider tests/test_plm_env.py \
  -k "${TEST_K:-graph_and_eager and cuda}" 2>&1 | tail -15 | tee "$OUT/cuda_tests.txt"
ls -la "$OUT"
