#!/usr/bin/env bash
# Builds snerl's plugin libraries and installs SNeRL's three into the Python package's
# plugin directory (scripting/python/snerl/plugin_libs/), plus the test plugins, including the
# out-of-tree depth head (its own workspace; CARGO_TARGET_DIR=target shares compiled deps).
# Usage: bash scripting/build_plugins.sh
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
cargo build --release -p snerl-semantic-field -p snerl-feature-field -p snerl-self-predictive \
  -p snerl-test-bad-abi -p snerl-test-panicky
CARGO_TARGET_DIR="$root/target" cargo build --release --manifest-path tests/plugins/depth-head/Cargo.toml
dest=scripting/python/snerl/plugin_libs
mkdir -p "$dest"
for lib in snerl_semantic_field snerl_feature_field snerl_self_predictive; do
  cp -f "target/release/lib$lib.so" "$dest/"
done
echo "plugins installed in $dest: $(ls "$dest" | tr '\n' ' ')"
