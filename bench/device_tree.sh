#!/usr/bin/env bash
# Keeps what travels to the device under its 64 MiB a call. The committed run archives
# (docs/results/runs/*/run.tar.gz, the resume points of unfinished runs, 18 MB each) are tracked
# files, so they would all travel: `out` moves them to ../bcp_stash/ and copies the runs named
# into .gpucarry/ (where bench/gpu_experiment.sh looks first); `in` moves them back. Figures and
# checks no device call reads (docs/media, docs/results/{curves,synthetic,checks}: 6.5 MB) go to
# ../bcp_stash/tree/ with them, so a fresh call's tree, .gpusite and one archive fit.
#   bash bench/device_tree.sh out [NAME ...]   before the device calls; prints what would travel
#   bash bench/device_tree.sh in               after them, before any commit (else git sees them deleted)
# Out, a call holds the tree (about 28 MB) and its carry: .gpusite (18 MB, bench/pack_site.sh) and
# one archive on a fresh machine; on a warm one (/tmp/site there) two archives and no .gpusite. An
# archive over 20 MiB (a four-layer head's: 36 MB; a six-layer one's: 54 MB) is
# copied as 15 MiB parts and a .sha256 (bench/carry_parts.sh) to carry over several calls on one
# warm machine.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
stash=../bcp_stash
idle_dirs="docs/media docs/results/curves docs/results/synthetic docs/results/checks"
whole_max=20971520  # 20 MiB: the tree (about 28 MB), .gpusite (18 MB) and one archive fit a call
case "${1:-}" in
  out)
    shift
    mkdir -p "$stash" .gpucarry
    for name in "$@"; do
      archive=docs/results/runs/$name/run.tar.gz
      [ -f "$archive" ] || archive=$stash/$name.run.tar.gz  # moved out by an earlier `out`
      [ -f "$archive" ] || { echo "no docs/results/runs/$name/run.tar.gz (nor $archive) to carry" >&2; exit 1; }
      # one that cannot travel beside .gpusite on a fresh call goes in parts over several calls
      if [ "$(stat -c %s "$archive")" -gt "$whole_max" ]; then
        bash bench/carry_parts.sh split "$archive" "$name"
      else
        rm -f ".gpucarry/$name.tar.gz".*; cp "$archive" ".gpucarry/$name.tar.gz"
      fi
    done
    for archive in docs/results/runs/*/run.tar.gz; do
      [ -f "$archive" ] || continue
      name=$(basename "$(dirname "$archive")")
      mv "$archive" "$stash/$name.run.tar.gz"
    done
    for dir in $idle_dirs; do
      [ -d "$dir" ] || continue
      mkdir -p "$stash/tree/$(dirname "$dir")"
      mv "$dir" "$stash/tree/$dir"
    done
    echo "tree that travels (tracked and untracked, not ignored): $(git ls-files -co --exclude-standard -z | du -cb --files0-from=- 2>/dev/null | tail -n 1 | cut -f1) bytes"
    for dir in .gpusite .whl .gpucarry; do
      [ -d "$dir" ] && echo "  $dir (if carried): $(du -sb "$dir" | cut -f1) bytes"
    done
    echo "the limit is 67108864 bytes a call; run 'bash bench/device_tree.sh in' after the calls"
    ;;
  in)
    for file in "$stash"/*.run.tar.gz; do
      [ -f "$file" ] || continue
      name=$(basename "$file" .run.tar.gz)
      mkdir -p "docs/results/runs/$name"
      mv "$file" "docs/results/runs/$name/run.tar.gz"
    done
    for dir in $idle_dirs; do
      [ -d "$stash/tree/$dir" ] || continue
      [ -e "$dir" ] && { echo "$dir is here and in $stash/tree: left both, merge by hand" >&2; continue; }
      mv "$stash/tree/$dir" "$dir"
    done
    [ -d "$stash/tree" ] && find "$stash/tree" -type d -empty -delete
    git status --short docs
    ;;
  *)
    echo "usage: bash bench/device_tree.sh out [NAME ...] | in" >&2; exit 2 ;;
esac
