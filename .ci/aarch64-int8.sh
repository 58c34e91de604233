#!/usr/bin/env bash
# int8 bit-exactness across targets and ISAs: `fourd firmware-expect` (the
# smoke clips on the int8 engine, checksums of every output and of every
# layer) for the blob firmware/run.sh built (run that first), on x86 with
# the kernels on scalar, avx2, avxvnni and avx512 and, cross-built, on
# aarch64 under qemu-aarch64 -cpu max on scalar, neon and neon-dot, plus
# each side's default (the compiled ISA, what the firmware runs). Every run
# must print the same lines; an ISA this x86 CPU lacks is reported as
# skipped on the result line (qemu's max CPU has every aarch64 one).
set -euo pipefail
cd "$(dirname "$0")/.."
blob=firmware/build/model.fdm
[ -f "$blob" ] || { echo "no $blob: run firmware/run.sh first"; exit 1; }
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
cargo build --release -p fourd-harness --bin fourd --target aarch64-unknown-linux-gnu
x86=./target/release/fourd
arm=(qemu-aarch64 -cpu max -L /usr/aarch64-linux-gnu
  target/aarch64-unknown-linux-gnu/release/fourd)

want="$("$x86" firmware-expect --blob "$blob")"
echo "$want"
same=("x86 default") skipped=() bad=0
check() { # NAME OUTPUT
  if [ "$2" == "$want" ]; then
    same+=("$1")
  else
    echo "$1: int8 checksum lines differ from x86 default:"
    diff <(echo "$want") <(echo "$2") || true
    bad=1
  fi
}
for isa in scalar avx2 avxvnni avx512; do
  if out="$("$x86" firmware-expect --blob "$blob" --isa "$isa" 2>&1)"; then
    check "x86 $isa" "$out"
  elif [[ "$out" == *"this CPU has no $isa"* ]]; then
    skipped+=("x86 $isa")
  else
    echo "x86 $isa: $out"; bad=1
  fi
done
check "aarch64 default" "$("${arm[@]}" firmware-expect --blob "$blob")"
for isa in scalar neon neon-dot; do
  check "aarch64 $isa" "$("${arm[@]}" firmware-expect --blob "$blob" --isa "$isa" 2>&1)"
done
combined="$(echo "$want" | sed -n 's/^checksum combined: //p')"
line="$(IFS=,; echo "${same[*]}" | sed 's/,/, /g')"
skip=""
[ "${#skipped[@]}" -eq 0 ] || skip="; skipped (this CPU lacks them): $(IFS=,; echo "${skipped[*]}" | sed 's/,/, /g')"
if [ "$bad" -ne 0 ]; then
  echo "cross-ISA int8 checksums: FAIL (identical only on: $line$skip)"
  exit 1
fi
echo "cross-ISA int8 checksums identical (combined $combined) on: $line$skip"
