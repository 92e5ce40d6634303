#!/usr/bin/env bash
# Runs every test of the project, set-up included: Rust (all crates, the wgpu backend on
# Mesa's lavapipe) and Python (the package, its Rust extension, cross-language tests).
# Usage: bash tests/run_all.sh
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

bash scripting/setup.sh

printf '\n== plugin libraries\n'
bash scripting/build_plugins.sh

printf '\n== Rust tests\n'
# --release shares compiled dependencies with the extension's release build.
cargo test --release --workspace --features snerl-core/wgpu,snerl-sac/wgpu

printf '\n== Python tests\n'
export MUJOCO_GL=egl HF_HUB_OFFLINE=1 SNERL_FAIL_ON_SKIP=1
.venv/bin/python -m pytest -q --durations=15 tests/python
