#!/usr/bin/env bash
# Builds the test plugins (wrong ABI version, panicking) and the out-of-tree depth head (its
# own workspace; CARGO_TARGET_DIR=target shares compiled deps). SNeRL's own three plugins are
# built and installed by scripting/setup.sh.
# Usage: bash scripting/build_plugins.sh
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
cargo build --release -p snerl-test-bad-abi -p snerl-test-panicky
CARGO_TARGET_DIR="$root/target" cargo build --release --manifest-path tests/plugins/depth-head/Cargo.toml
echo "test plugins built in target/release"
