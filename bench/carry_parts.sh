#!/usr/bin/env bash
# A run archive too large for one device call's carry (64 MiB a call, the tree and .gpusite
# included; a four-layer head's archive is 36 MB, a six-layer one's 54 MB) travels in
# parts over several calls.
#   bash bench/carry_parts.sh split ARCHIVE NAME   here: .gpucarry/NAME.tar.gz.partNN (PART_BYTES,
#                                                  15 MiB) and .gpucarry/NAME.tar.gz.sha256 (its hash
#                                                  and part count); bench/device_tree.sh out calls it
#   bash bench/carry_parts.sh join NAME            there (bench/gpu_experiment.sh calls it): keeps each
#                                                  call's parts of a split in CARRY_DIR (/tmp/carry, which a
#                                                  warm machine keeps between calls) and, once all have
#                                                  come and the hash matches, writes .gpucarry/NAME.tar.gz;
#                                                  parts without a .sha256 are joined as they came
# join exits 0 when the archive is ready or NAME came whole (or not at all), 3 while parts are
# missing (it names them), so that a partial archive is never resumed from.
set -uo pipefail
part_bytes=${PART_BYTES:-15728640}
case "${1:-}" in
  split)
    archive=$2; name=$3
    mkdir -p .gpucarry
    rm -f ".gpucarry/$name.tar.gz" ".gpucarry/$name.tar.gz.part"* ".gpucarry/$name.tar.gz.sha256"
    split -b "$part_bytes" -d "$archive" ".gpucarry/$name.tar.gz.part" || exit 1
    count=$(ls ".gpucarry/$name.tar.gz.part"* | wc -l)
    echo "$(sha256sum < "$archive" | cut -d' ' -f1) $count" > ".gpucarry/$name.tar.gz.sha256"
    echo "$name: $count parts of at most $part_bytes bytes in .gpucarry; carry .gpucarry/$name.tar.gz.sha256 with the" \
      "first of them, the others in later calls on the same (warm) machine"
    ;;
  join)
    name=$2
    keep=${CARRY_DIR:-/tmp/carry}
    sum=".gpucarry/$name.tar.gz.sha256"
    mkdir -p "$keep"
    # parts of another split (another hash) are stale: a newer archive replaces them
    if [ -f "$sum" ] && ! cmp -s "$sum" "$keep/$name.tar.gz.sha256"; then
      rm -f "$keep/$name.tar.gz.part"*; cp "$sum" "$keep/"
    fi
    if [ ! -f "$keep/$name.tar.gz.sha256" ]; then
      # no split of ours: parts (if any) all came in this call, as a returned archive's do; joined
      # as they are, not kept (kept, they would later overwrite an archive carried whole), and the
      # archive's own checks catch a truncated one
      if ls ".gpucarry/$name.tar.gz.part"* >/dev/null 2>&1; then
        cat ".gpucarry/$name.tar.gz.part"* > ".gpucarry/$name.tar.gz"
      fi
      exit 0
    fi
    if ls ".gpucarry/$name.tar.gz.part"* >/dev/null 2>&1; then cp ".gpucarry/$name.tar.gz.part"* "$keep/"; fi
    read -r want count < "$keep/$name.tar.gz.sha256"
    missing=()
    for ((i = 0; i < count; i++)); do
      part=$(printf "%s.tar.gz.part%02d" "$name" "$i")
      [ -f "$keep/$part" ] || missing+=("$part")
    done
    if [ ${#missing[@]} -gt 0 ]; then
      echo "$name: ${#missing[@]} of $count parts not here yet (${missing[*]}): carry them in the next call on this machine" >&2
      exit 3
    fi
    cat "$keep/$name.tar.gz.part"* > ".gpucarry/$name.tar.gz"
    if [ "$(sha256sum < ".gpucarry/$name.tar.gz" | cut -d' ' -f1)" != "$want" ]; then
      rm -f ".gpucarry/$name.tar.gz"
      echo "$name: the $count parts joined do not match $sum: split the archive again (bench/device_tree.sh out $name)" >&2
      exit 3
    fi
    rm -f "$keep/$name.tar.gz".*  # joined: the parts' work is done (the archive stays in .gpucarry)
    ;;
  *)
    echo "usage: bash bench/carry_parts.sh split ARCHIVE NAME | join NAME" >&2; exit 2 ;;
esac
