#!/usr/bin/env bash
# Packs the GPU wheels (.whl/, from ../shared/tools/gpu-wheels.sh) into .gpusite/site.tar.xz: the
# same files unpacked as `pip install --target` lays them out, xz-compressed, 18 MB instead of the
# wheels' 37. The device takes at most 64 MiB out per call; the tree is about 18 MB, so the
# wheels leave no room for an 18 MB run archive and the packed site does. bench/gpu_env.sh
# unpacks it into /tmp/site on the device (and reuses /tmp/site on a warm machine).
#   bash bench/pack_site.sh      then carry ".gpusite" (and no ".whl") in the device calls
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
ls .whl/*.whl >/dev/null 2>&1 || { echo "no wheels in .whl/: run ../shared/tools/gpu-wheels.sh tqdm first" >&2; exit 1; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/site" .gpusite
for wheel in .whl/*.whl; do
  python3 -m zipfile -e "$wheel" "$work/site/"
done
if ls -d "$work"/site/*.data >/dev/null 2>&1; then
  echo "a wheel has a .data folder, which plain unpacking does not install: carry .whl instead" >&2; exit 1
fi
tar -C "$work" -cf - site | xz -9 -T0 > .gpusite/site.tar.xz.tmp
mv .gpusite/site.tar.xz.tmp .gpusite/site.tar.xz
ls -la .gpusite/site.tar.xz
