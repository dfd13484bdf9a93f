#!/usr/bin/env bash
# Set up modp-bench on a fresh machine: Vulkan (for ManiSkill/SAPIEN), a virtual environment with a CPU
# torch, the package itself, and ManiSkill assets. Idempotent: rerunning it only does what is missing.
#   bash scripts/setup.sh            # creates .venv in the repository root
#   VENV=/path bash scripts/setup.sh
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
TORCH_VERSION="${TORCH_VERSION:-2.13.0}"
say() { printf '[setup] %s\n' "$*"; }

# --- 1. Vulkan --------------------------------------------------------------------------------------
have_vulkan_icd() { compgen -G '/usr/share/vulkan/icd.d/*.json' >/dev/null || compgen -G '/etc/vulkan/icd.d/*.json' >/dev/null; }
mesa_major() { dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | sed -E 's/^([0-9]+:)?([0-9]+).*/\2/'; }
need_mesa=0
if ! have_vulkan_icd; then need_mesa=1; fi
if [ -f /etc/debian_version ] && [ "$(mesa_major || echo 0)" != "" ] && [ "${need_mesa}" = 0 ]; then
  m="$(mesa_major || true)"; if [ -n "$m" ] && [ "$m" -lt 24 ]; then need_mesa=1; fi
fi
if [ "$need_mesa" = 1 ]; then
  if [ "$(id -u)" = 0 ] && [ -f /etc/os-release ] && grep -q '^ID=debian' /etc/os-release; then
    . /etc/os-release
    if [ "${VERSION_CODENAME:-}" = bookworm ]; then
      say "installing Mesa lavapipe (software Vulkan) from bookworm-backports"
      mirror="$(awk '/^URIs:/{print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)"
      mirror="${mirror:-http://deb.debian.org/debian}"
      cat > /etc/apt/sources.list.d/modp-bench-backports.sources <<SRC
Types: deb
URIs: $mirror
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
      apt-get update -qq
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null
    else
      say "installing Mesa lavapipe (software Vulkan)"
      apt-get update -qq
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
    fi
  else
    say "ERROR: no usable Vulkan driver. ManiSkill needs one even for state observations."
    say "Fix: install a Vulkan driver (GPU driver, or Mesa lavapipe >= 24: on Debian 12 'apt-get install -t bookworm-backports mesa-vulkan-drivers', as root)."
    exit 1
  fi
fi

# --- 2. Virtual environment with a CPU torch --------------------------------------------------------
if [ ! -x "$VENV/bin/python" ]; then say "creating $VENV"; "$PY" -m venv "$VENV"; fi
VPY="$VENV/bin/python"
"$VPY" -m pip install -q --upgrade pip >/dev/null
if ! "$VPY" -c 'import torch' >/dev/null 2>&1; then
  say "installing torch==$TORCH_VERSION (CPU build where available)"
  "$VPY" -m pip install -q "torch==$TORCH_VERSION" \
    || "$VPY" -m pip install -q "torch==$TORCH_VERSION" --index-url https://download.pytorch.org/whl/cpu
fi
say "installing modp-bench and its dependencies"
"$VPY" -m pip install -q -e "$ROOT[${EXTRAS:-dev,ray}]"

# --- 3. ManiSkill assets ----------------------------------------------------------------------------
# MS_ASSET_DIR set: used as is. Else a project-local copy of ../shared/maniskill_assets when present.
# Else ManiSkill downloads what it needs itself (MS_SKIP_ASSET_DOWNLOAD_PROMPT=1, set by modp-bench).
if [ -z "${MS_ASSET_DIR:-}" ] && [ -d "$ROOT/../shared/maniskill_assets/data" ]; then
  if [ ! -d "$ROOT/.maniskill/data/robots/xarm6" ]; then
    say "copying ManiSkill assets from ../shared/maniskill_assets to .maniskill/"
    mkdir -p "$ROOT/.maniskill"
    cp -r "$ROOT/../shared/maniskill_assets/data" "$ROOT/.maniskill/"
    chmod -R u+w "$ROOT/.maniskill"
  fi
fi
say "done. Activate with: source $VENV/bin/activate"
