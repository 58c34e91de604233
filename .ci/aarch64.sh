#!/usr/bin/env bash
# The kernel property tests (and the int8 bit-exactness checks) cross-built
# for aarch64-unknown-linux-gnu and run under qemu-aarch64 -cpu max.
# Needs gcc-aarch64-linux-gnu, libc6-dev-arm64-cross and qemu-user (apt).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -cpu max -L /usr/aarch64-linux-gnu"
tests=(numerics fmath linear attention conv2d layer_norm softmax dq sparse_conv isa)
args=()
for t in "${tests[@]}"; do args+=(--test "$t"); done
cargo test --target aarch64-unknown-linux-gnu "${args[@]}"
