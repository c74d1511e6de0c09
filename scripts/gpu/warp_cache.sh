#!/usr/bin/env bash
# warp_cache.sh save | restore FILE: carry Warp's compiled kernels from one GPU machine to the next.
# A fresh machine compiles every Warp module of the PLM step before the trainer's first iteration (4 min 12 s on an
# H200, 2026-12-16). `save` writes the kernel cache's binaries and their metadata (not the generated sources, which a
# cached binary does not need) to $OUT/warp_cache.tgz, split into 15 MiB parts when larger; keep it in
# runs_carry/ and `restore runs_carry/warp_cache.tgz` (parts are joined) on the next machine before training.
# Warp checks each module's hash and architecture itself, so a stale or foreign entry is compiled again, never used.
set -euo pipefail
cache=$(python3 -c "import warp as wp; wp.config.quiet = True; wp.init(); print(wp.config.kernel_cache_dir)" 2>/dev/null | tail -n 1)
case "${1:-}" in
  save)
    du -sh "$cache"
    tar -C "$cache" -czf "$OUT/warp_cache.tgz" --exclude='*.cu' --exclude='*.cpp' .
    limit=$((15 * 1024 * 1024))
    if [ "$(stat -c %s "$OUT/warp_cache.tgz")" -gt "$limit" ]; then
      split -b "$limit" "$OUT/warp_cache.tgz" "$OUT/warp_cache.tgz.part" && rm "$OUT/warp_cache.tgz"
    fi
    ls -la "$OUT"/warp_cache.tgz*
    ;;
  restore)
    file=${2:?restore needs the saved file}
    mkdir -p "$cache"
    # shellcheck disable=SC2086
    cat $(ls "$file" "$file".part* 2>/dev/null) | tar -C "$cache" -xzf -
    echo "restored $(find "$cache" -name '*.meta' | wc -l) cached modules into $cache"
    ;;
  *) echo "usage: warp_cache.sh save | restore FILE" >&2; exit 2 ;;
esac
