#!/usr/bin/env bash
# Sets up everything snerl needs on a fresh Debian machine, idempotently:
#   system packages (headless OpenGL for MuJoCo, Mesa's Vulkan driver for the wgpu backend),
#   the virtual environment .venv with the Python dependencies (extras: SNERL_EXTRAS),
#   and the Rust extension built into it by maturin (release).
# Usage: bash scripting/setup.sh        (from anywhere; paths are relative to the repository)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
extras="${SNERL_EXTRAS:-torch,torchrl,lerobot,test,ray}"

step() { printf '\n== %s\n' "$*"; }

need_apt=()
for pkg in libegl1 libgl1 libgles2 libvulkan1 mesa-vulkan-drivers; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if ((${#need_apt[@]})); then
  step "system packages: ${need_apt[*]}"
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null
  else
    echo "missing system packages ${need_apt[*]}: run as root or 'sudo apt-get install ${need_apt[*]}'" >&2
    exit 1
  fi
fi

if [ ! -x .venv/bin/python ]; then
  step "virtual environment .venv"
  python3 -m venv .venv
fi
py=.venv/bin/python
stamp=.venv/.snerl-deps
want="$(cat scripting/pyproject.toml scripting/constraints.txt | sha256sum | cut -d' ' -f1) $extras"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  step "Python dependencies (extras: $extras)"
  # The extras need disk: torch's CUDA wheels are ~4 GB compressed and ~7 GB installed (PyPI
  # has no CPU-only Linux torch), the venv ~8.7 GB in all, and one CI machine ran out
  # ("[Errno 28] No space left on device"). Free space is printed first to explain such a
  # failure, and pip's cache is off so that no second copy of the wheels stays behind.
  echo "free disk at $root: $(df -h --output=avail "$root" | tail -1 | tr -d ' ') (extras torch,lerobot need ~9 GB)"
  export PIP_NO_CACHE_DIR=1
  "$py" -m pip install -q --upgrade pip
  # Install the declared dependencies (not the package itself: maturin builds it below).
  "$py" - "$extras" <<'PY' > .venv/requirements.txt
import sys, tomllib
project = tomllib.load(open("scripting/pyproject.toml", "rb"))["project"]
deps = list(project["dependencies"])
for extra in filter(None, sys.argv[1].split(",")):
    deps += project["optional-dependencies"][extra]
deps.append("maturin>=1.7,<2")
print("\n".join(deps))
PY
  # The tested versions (constraints.txt) within the package's declared ranges.
  "$py" -m pip install -q -r .venv/requirements.txt -c scripting/constraints.txt
  echo "$want" > "$stamp"
fi

step "Rust extension and the plugins (maturin develop --release; build.rs puts the plugins in snerl/plugin_libs/)"
# Unlink the installed extension first: a running process keeps its copy instead of seeing
# the file overwritten in place (which crashes it).
rm -f scripting/python/snerl/_snerl*.so
(cd scripting && VIRTUAL_ENV="$root/.venv" PATH="$root/.venv/bin:$PATH" maturin develop --release -q 2>&1 | grep -v '^📦\|^🔗\|^🐍\|^⚠️' || true)
"$py" -c "import snerl._snerl as m; print('snerl extension', m.core_version(), 'ok')"
