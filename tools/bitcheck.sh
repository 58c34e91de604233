#!/usr/bin/env bash
# Bit-identity fingerprint of the engine's numerics, for refactors that must
# not change a bit (one skeleton per op, the ISA layer): f32 layer traces,
# int8 and mixed-precision step checksums, on the tiny and small configs and
# the shipped model. Prints one `name sha256` line per artefact; run it
# before and after a change and diff the two outputs.
#   tools/bitcheck.sh [FOURD_BIN]   (default: target/release/fourd)
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
fourd="${1:-$root/target/release/fourd}"
kitti="${FOURD_DATA:-$root/../shared/data}/semantickitti/sequences/00"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
h() { sha256sum "$1" | cut -d" " -f1; }
ht() { python3 "$root/tools/safetensors_digest.py" "$1"; }

"$fourd" init-model --config tiny --seed 1 --out "$work/tiny.safetensors" >/dev/null
"$fourd" trace --model "$work/tiny.safetensors" --config tiny --sim 3 --frames 2 \
  --out "$work/tiny-trace.safetensors" >/dev/null
echo "f32 tiny trace $(ht "$work/tiny-trace.safetensors")"
for spec in "int8::" "mixed:--keep-float:40" "allfloat:--keep-float:1000"; do
  IFS=: read -r name flag n <<<"$spec"
  args=()
  [ -n "$flag" ] && args=("$flag" "$n")
  "$fourd" calibrate --model "$work/tiny.safetensors" --config tiny --data "$kitti" \
    --method mse --clips 2 --sweep-points 1024 "${args[@]}" --out "$work/$name.fdm" >/dev/null 2>&1
  echo "$name tiny blob $(h "$work/$name.fdm")"
  "$fourd" firmware-expect --blob "$work/$name.fdm" --config tiny >"$work/$name.txt"
  echo "$name tiny steps $(h "$work/$name.txt")"
done
shipped="$root/models/small.safetensors"
if [ -f "$shipped" ]; then
  "$fourd" trace --model "$shipped" --config small --semantickitti "$kitti" --classes nuscenes --frames 2 --score-threshold 0.3 \
    --out "$work/small-trace.safetensors" >/dev/null
  echo "f32 small trace $(ht "$work/small-trace.safetensors")"
fi
