#!/usr/bin/env bash
# Guest instructions of one `tiny` int8 engine step under qemu-aarch64 -cpu
# max, per ISA (scalar, neon, neon-dot), and the scalar / neon-dot ratio
# (issue 14's aarch64 target: at least 4x).
#   tools/qemu-step-insns.sh [--profile] [BLOB]
# How: tools/qemu-insns.sh counts every guest instruction of
#   fourd bench --config tiny --blob BLOB --sim 1 --threads 1 --warmup 0
#               --profile-runs 1 --isa ISA --runs N
# for N = 1 and N = 2; the two runs differ by exactly one timed
# `Engine::step` (same clip, the engine reset before each step), so the
# difference is one step with loading, the simulated clip and the profile
# run cancelled. The counts vary by a few thousand instructions between
# identical runs. --profile adds, per ISA, the step's instructions per
# function (tools/qemu-insns-profile.py).
# BLOB: the tiny int8 blob (default firmware/build/model.fdm, which
# firmware/run.sh builds). Env FOURD_AARCH64 overrides the binary (default
# target/aarch64-unknown-linux-gnu/release/fourd, built here if missing).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
profile=0
[ "${1:-}" != "--profile" ] || { profile=1; shift; }
blob="${1:-$root/firmware/build/model.fdm}"
[ -f "$blob" ] || { echo "$0: no blob $blob (run firmware/run.sh)" >&2; exit 1; }
bin="${FOURD_AARCH64:-$root/target/aarch64-unknown-linux-gnu/release/fourd}"
if [ ! -x "$bin" ]; then
  (cd "$root" && CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc \
    cargo build --release -p fourd-harness --bin fourd --target aarch64-unknown-linux-gnu >&2)
fi
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
declare -A step
for isa in scalar neon neon-dot; do
  for n in 1 2; do
    [ "$profile" -eq 0 ] || export QEMU_INSNS_TBS="$tmp/$isa.$n.tbs"
    c[$n]="$("$root/tools/qemu-insns.sh" "$bin" bench --config tiny --blob "$blob" --sim 1 \
      --threads 1 --warmup 0 --profile-runs 1 --isa "$isa" --runs "$n" 2>"$tmp/log")" ||
      { cat "$tmp/log" >&2; exit 1; }
  done
  step[$isa]=$((c[2] - c[1]))
  printf '%-9s %13d guest instructions per tiny step (runs=1: %d, runs=2: %d)\n' \
    "$isa" "${step[$isa]}" "${c[1]}" "${c[2]}"
  if [ "$profile" -eq 1 ]; then
    NM="${NM:-aarch64-linux-gnu-nm}" python3 "$root/tools/qemu-insns-profile.py" "$bin" \
      "$tmp/$isa.2.tbs" --minus "$tmp/$isa.1.tbs" --top 25 | sed 's/^/    /'
  fi
done
awk -v s="${step[scalar]}" -v n="${step[neon]}" -v d="${step[neon-dot]}" 'BEGIN {
  r = s / d
  printf "aarch64 tiny step: scalar / neon = %.2fx, scalar / neon-dot = %.2fx fewer guest instructions (target >= 4x: %s)\n",
    s / n, r, (r >= 4 ? "met" : sprintf("missed by %.2fx", 4 / r))
}'
