#!/usr/bin/env bash
# Builds the plugin libraries the Rust tests load from target/release: SNeRL's plugins (the
# package's own copies are built by the extension's build.rs into target/plugins), the test
# plugins (wrong ABI version, panicking) and the out-of-tree depth head (its own workspace;
# CARGO_TARGET_DIR=target shares compiled deps).
# Usage: bash scripting/build_plugins.sh
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
cargo build --release -p snerl-semantic-field -p snerl-feature-field -p snerl-self-predictive -p snerl-sac \
  -p snerl-pixel-encoder -p snerl-cnn-ae -p snerl-test-bad-abi -p snerl-test-panicky --features snerl-sac/wgpu
CARGO_TARGET_DIR="$root/target" cargo build --release --manifest-path tests/plugins/depth-head/Cargo.toml
echo "plugins and test plugins built in target/release"
