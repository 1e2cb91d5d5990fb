#!/usr/bin/env bash
# Cross-builds Vigil for aarch64 (the Jetson-class vehicle computer) on an x86_64 Debian machine
# and runs the agent's unit tests under qemu-user:
#   1. installs what is missing: the Rust target, Debian's cross gcc and libc, qemu-user-static;
#   2. builds the shipped binaries (vigil-agent, vigil, vigil-sensor, vigil-sim-detector) with
#      the `dist` profile (release, stripped) into target/aarch64-unknown-linux-gnu/dist/;
#   3. runs `cargo test -p agent --lib` for aarch64, qemu-aarch64-static as the test runner.
# Usage: deploy/cross-aarch64.sh [--no-tests]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
target=aarch64-unknown-linux-gnu
step() { printf '\n== %s (%s)\n' "$*" "$(date -u +%H:%M:%S)"; }

step "toolchain for $target"
rustup target list --installed | grep -qx "$target" || rustup target add "$target"
missing=()
for p in gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user-static; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if ((${#missing[@]})); then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi
# The linker, the C compiler of the -sys crates (zstd), and the test runner.
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
export AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64-static -L /usr/aarch64-linux-gnu"

step "cross-build (dist profile: release, stripped)"
cargo build --profile dist --target "$target" -p agent -p sensors --bins
file "target/$target/dist/vigil-agent" 2>/dev/null || true
ls -l "target/$target/dist/"{vigil-agent,vigil,vigil-sensor,vigil-sim-detector}

if [[ "${1:-}" != "--no-tests" ]]; then
  step "agent unit tests under qemu-aarch64"
  cargo test --target "$target" -p agent --lib
fi
step "done"
