#!/usr/bin/env bash
# GPU run for issues 3 and 4, part 1: the tests that take a device on CUDA (every kernel family against its NumPy
# reference, the graph-vs-eager environment test), then the kernel benchmark (KERNELS_S=0 skips it: measured on an
# H200 on 2026-12-16, benchmarks/results/kernels_gpu.*). Writes under $OUT. Run on the GPU machine after
# `source /tmp/decplm-gpu/env.sh`, from the repository root. Part 2 is env_ab.sh.
set -uo pipefail
python3 "$(dirname "$0")/check_deps.py" || exit 1  # a package left out of the staging stops the job here
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
git rev-parse HEAD 2>/dev/null | tee "$OUT/commit.txt"
# -k cuda: the cuda:0 parametrizations only (the CPU ones would first build every CPU kernel on this machine).
DECPLM_TEST_DEVICES=cuda timeout "${TEST_S:-240}" python -m pytest -q -rf -p no:cacheprovider \
  ${TESTS:-tests/test_kernels_*.py tests/test_plm_env.py} -k "${TEST_K:-cuda}" 2>&1 | grep -v '^Module ' \
  | tail -40 | tee "$OUT/cuda_tests.txt"
if [ "${KERNELS_S:-150}" != 0 ]; then
  timeout "${KERNELS_S:-150}" python -m decplm bench kernels --device "${DEVICE:-cuda}" --worlds "${KERNEL_WORLDS:-4096,16384,1024,256}" \
    --json "$OUT/kernels_gpu.json" 2>&1 | grep -v '^Module ' | tail -40
fi
ls -la "$OUT"
