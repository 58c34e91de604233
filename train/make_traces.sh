#!/usr/bin/env bash
# Writes the fourd f32 reference traces the per-module parity tests read
# (train/tests/test_{lidar,image,decoder}_parity.py via FOURD_TRACES):
# seeded models and traces of the sim drive, a SemanticKITTI clip and the
# nuScenes sample. Usage: train/make_traces.sh OUT_DIR [tiny|all]
# (tiny: the three tiny traces, what the test command uses, ~100 MB;
# all: also the embedded ones, ~3.5 GB). FOURD_BIN picks the binary.
set -euo pipefail
out="${1:?usage: make_traces.sh OUT_DIR [tiny|all]}"
which="${2:-tiny}"
root="$(cd "$(dirname "$0")/.." && pwd)"
fourd="${FOURD_BIN:-$root/target/release/fourd}"
data="${FOURD_DATA:-$root/../shared/data}"
kitti="$data/semantickitti/sequences/00"
nusc="$data/nuscenes"
mkdir -p "$out"
rm -f "$out/READY"
configs=(tiny)
[ "$which" = all ] && configs+=(embedded)
for c in "${configs[@]}"; do
  pts=4096; [ "$c" = embedded ] && pts=16384
  "$fourd" init-model --config "$c" --seed 1 --out "$out/${c}_seeded.safetensors" >/dev/null
  "$fourd" init-model --config "$c" --seed 1 --classes semantickitti \
    --out "$out/${c}_seeded_kitti.safetensors" >/dev/null
  "$fourd" trace --model "$out/${c}_seeded.safetensors" --config "$c" --sim 7 --frames 2 \
    --out "$out/${c}_sim.safetensors" >/dev/null
  "$fourd" trace --model "$out/${c}_seeded_kitti.safetensors" --config "$c" --classes semantickitti \
    --semantickitti "$kitti" --frames 2 --max-points "$pts" --out "$out/${c}_kitti.safetensors" >/dev/null
  "$fourd" trace --model "$out/${c}_seeded.safetensors" --config "$c" --nuscenes "$nusc" --frames 1 \
    --out "$out/${c}_nusc.safetensors" >/dev/null
done
touch "$out/READY"
