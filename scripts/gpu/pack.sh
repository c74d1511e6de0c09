#!/usr/bin/env bash
# pack.sh RUN_DIR NAME [KEEP_EVERY]: put a run directory into $OUT so that it comes back from the GPU machine.
# $OUT/NAME.tgz holds the run without its periodic checkpoints (last.pt, config, logs); with KEEP_EVERY, periodic
# checkpoints whose iteration is a multiple of it go into $OUT/NAME_ckpts.tgz, at most CKPT_MB megabytes of them
# (default 30), evenly spaced and always the newest. Files over 15 MiB are split into .partaa, .partab, ... (the
# device returns at most 8 files of at most 16 MiB each: a 20 MB tarball was dropped whole on 2026-12-16).
# Join with `cat NAME.tgz.part* > NAME.tgz`.
set -uo pipefail
run=$1; name=$2; keep=${3:-0}
limit=$((15 * 1024 * 1024))
finish() {  # finish FILE: split it when it is over the limit
  if [ "$(stat -c %s "$1")" -gt "$limit" ]; then split -b "$limit" "$1" "$1.part" && rm "$1"; fi
}
tar -C "$run" -czf "$OUT/$name.tgz" --exclude 'iteration_*.pt' . && finish "$OUT/$name.tgz"
if [ "$keep" -gt 0 ]; then
  files=$(python3 - "$run" "$keep" "${CKPT_MB:-30}" <<'EOF'
import sys
from pathlib import Path

run, keep, budget = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]) * 1e6
kept = sorted(p for p in (run / "checkpoints").glob("iteration_*.pt") if int(p.stem.split("_")[1]) % keep == 0)
if kept:
    count = max(1, min(len(kept), int(budget // max(p.stat().st_size for p in kept))))
    # Evenly spaced over the run, ending with the newest.
    picks = [kept[-1]] if count == 1 else [kept[round(i * (len(kept) - 1) / (count - 1))] for i in range(count)]
    print(" ".join(str(p.relative_to(run)) for p in picks))
EOF
)
  if [ -n "$files" ]; then
    # shellcheck disable=SC2086
    tar -C "$run" -czf "$OUT/${name}_ckpts.tgz" $files && finish "$OUT/${name}_ckpts.tgz"
  fi
fi
