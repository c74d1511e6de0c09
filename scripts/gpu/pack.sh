#!/usr/bin/env bash
# pack.sh RUN_DIR NAME [KEEP_EVERY]: put a run directory into $OUT so that it comes back from the GPU machine.
# $OUT/NAME.tgz holds the run without its periodic checkpoints (last.pt, config, logs); with KEEP_EVERY, every
# KEEP_EVERY-th periodic checkpoint goes into $OUT/NAME_ckpts.tgz. Files over 15 MiB are split into .partaa,
# .partab, ... (the device returns files of at most 16 MiB: a 20 MB tarball was dropped whole on 2026-12-16).
# Join with `cat NAME.tgz.part* > NAME.tgz`.
set -uo pipefail
run=$1; name=$2; keep=${3:-0}
limit=$((15 * 1024 * 1024))
finish() {  # finish FILE: split it when it is over the limit
  if [ "$(stat -c %s "$1")" -gt "$limit" ]; then split -b "$limit" "$1" "$1.part" && rm "$1"; fi
}
tar -C "$run" -czf "$OUT/$name.tgz" --exclude 'iteration_*.pt' . && finish "$OUT/$name.tgz"
if [ "$keep" -gt 0 ]; then
  files=$(cd "$run" && for f in checkpoints/iteration_*.pt; do
    [ -f "$f" ] || continue; n=${f##*_}; n=$((10#${n%.pt})); [ $((n % keep)) -eq 0 ] && echo "$f"; done)
  if [ -n "$files" ]; then
    # shellcheck disable=SC2086
    tar -C "$run" -czf "$OUT/${name}_ckpts.tgz" $files && finish "$OUT/${name}_ckpts.tgz"
  fi
fi
