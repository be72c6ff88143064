#!/usr/bin/env bash
# Fresh-machine setup for mopa-rl: virtual environment, torch, the project, and a Vulkan driver
# that SAPIEN can render with. Idempotent: a second run only re-checks and exits in seconds.
#
# Environment knobs:
#   MOPA_VENV          virtual environment folder (default: .venv in the repository)
#   MOPA_PYTHON        interpreter that creates the venv (default: python3.11, else python3)
#   MOPA_TORCH_INDEX   extra pip index for torch (e.g. https://download.pytorch.org/whl/cpu on a
#                      machine whose default index would give a CUDA build it cannot use)
#   MOPA_SKIP_VULKAN=1 skip the Vulkan check (model/data work only; simulation will not start)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="${MOPA_VENV:-$ROOT/.venv}"
PY="$VENV/bin/python"
TORCH_SPEC="torch==2.13.0"
# The exact versions tested together (pyproject.toml keeps ranges); every pip call here uses them.
CONSTRAINTS="$ROOT/constraints.txt"
STAMP="$VENV/.mopa-setup-stamp"
export MS_ASSET_DIR="${MS_ASSET_DIR:-$ROOT/.maniskill}"

log() { printf '[setup] %s\n' "$*"; }
die() { printf '[setup] ERROR: %s\n' "$*" >&2; exit 1; }

# The stamp records what the venv was built from (the constraints included: a changed pin must
# reinstall); when it matches, nothing is reinstalled.
want_stamp() { cat pyproject.toml constraints.txt scripts/setup.sh | sha256sum | cut -d' ' -f1; }

pick_python() {
  if [ -n "${MOPA_PYTHON:-}" ]; then echo "$MOPA_PYTHON"; return; fi
  for c in python3.11 python3; do
    if command -v "$c" >/dev/null 2>&1; then echo "$c"; return; fi
  done
  die "no python3 found; install Python 3.11"
}

ensure_venv() {
  if [ ! -x "$PY" ]; then
    local base; base="$(pick_python)"
    "$base" -c 'import sys; sys.exit(0 if sys.version_info[:2] >= (3, 11) else 1)' \
      || die "$base is $("$base" --version 2>&1); mopa-rl needs Python >= 3.11 (set MOPA_PYTHON)"
    log "creating virtual environment at $VENV with $base"
    "$base" -m venv "$VENV"
    "$PY" -m pip install -q --upgrade pip
  fi
}

ensure_python_packages() {
  [ -f "$CONSTRAINTS" ] || die "missing $CONSTRAINTS (the tested pins; restore it from git)"
  if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$(want_stamp)" ] \
     && "$PY" -c 'import torch, mopa_rl' >/dev/null 2>&1; then
    log "python packages already installed ($(basename "$VENV"))"
    return
  fi
  # torch first and pinned: an unpinned torch (asked for by any other package) resolves to a
  # multi-GB CUDA build, and a machine without CUDA has no use for it.
  if ! "$PY" -c 'import torch, sys; sys.exit(0 if torch.__version__.startswith("2.13.0") else 1)' >/dev/null 2>&1; then
    log "installing $TORCH_SPEC"
    if [ -n "${MOPA_TORCH_INDEX:-}" ]; then
      "$PY" -m pip install -q -c "$CONSTRAINTS" "$TORCH_SPEC" --extra-index-url "$MOPA_TORCH_INDEX"
    else
      "$PY" -m pip install -q -c "$CONSTRAINTS" "$TORCH_SPEC"
    fi
  fi
  log "installing mopa-rl (editable) with dev extras, pinned by $(basename "$CONSTRAINTS")"
  "$PY" -m pip install -q -c "$CONSTRAINTS" -e ".[dev]"
  "$PY" -m pip check >/dev/null || { "$PY" -m pip check; die "pip check failed"; }
  want_stamp > "$STAMP"
}

vulkan_ok() { "$PY" -c "from mopa_rl.envs.vulkan import main; raise SystemExit(main([\"--quiet\"]))" >/dev/null 2>&1; }

# URIs of the machine's own Debian archive (not the security archive), from deb822 or one-line
# sources; the backports entry reuses them so that mirrors and proxies keep working.
debian_uris() {
  "$PY" - <<'PYEOF'
import glob, re
uris = []
for path in sorted(glob.glob("/etc/apt/sources.list.d/*.sources")):
    for stanza in re.split(r"\n\s*\n", open(path).read()):
        fields = {}
        for line in stanza.splitlines():
            if ":" in line and not line.lstrip().startswith("#"):
                k, v = line.split(":", 1)
                fields[k.strip().lower()] = v.split()
        if "bookworm" in fields.get("suites", []) and "deb" in fields.get("types", []):
            uris += [u for u in fields.get("uris", []) if "security" not in u]
for path in ["/etc/apt/sources.list", *sorted(glob.glob("/etc/apt/sources.list.d/*.list"))]:
    try:
        lines = open(path).read().splitlines()
    except OSError:
        continue
    for line in lines:
        parts = re.sub(r"\[[^]]*\]", "", line.split("#", 1)[0]).split()
        if len(parts) >= 3 and parts[0] == "deb" and parts[2] == "bookworm" and "security" not in parts[1]:
            uris.append(parts[1])
print(" ".join(dict.fromkeys(uris)))
PYEOF
}

install_lavapipe_debian12() {
  local sudo=""
  if [ "$(id -u)" != "0" ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then sudo="sudo"; else
      die "installing Mesa >= 25 (lavapipe) needs root. Run as root or with sudo:
  apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1
after adding a bookworm-backports entry to /etc/apt/sources.list.d/"
    fi
  fi
  local uris; uris="$(debian_uris)"
  [ -n "$uris" ] || die "found no Debian bookworm entry in /etc/apt/sources*; add one, or install Mesa >= 25 lavapipe yourself"
  local list=/etc/apt/sources.list.d/mopa-rl-bookworm-backports.sources
  log "adding bookworm-backports ($uris) in $list"
  printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
    "$uris" | $sudo tee "$list" >/dev/null
  log "installing Mesa lavapipe from bookworm-backports (apt-get)"
  DEBIAN_FRONTEND=noninteractive $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq -t bookworm-backports \
    mesa-vulkan-drivers libvulkan1 >/dev/null
}

ensure_vulkan() {
  if [ "${MOPA_SKIP_VULKAN:-0}" = "1" ]; then log "MOPA_SKIP_VULKAN=1: not checking Vulkan"; return; fi
  if vulkan_ok; then log "Vulkan: SAPIEN can create a render device"; return; fi
  log "Vulkan: SAPIEN cannot create a render device"
  local id="" ver=""
  if [ -r /etc/os-release ]; then id="$(. /etc/os-release; echo "${ID:-}")"; ver="$(. /etc/os-release; echo "${VERSION_ID:-}")"; fi
  if [ "$id" = "debian" ] && [ "$ver" = "12" ]; then
    install_lavapipe_debian12
  else
    "$PY" -c "from mopa_rl.envs.vulkan import main; raise SystemExit(main())" || true
    die "no SAPIEN-capable Vulkan driver on ${id:-unknown} ${ver}. Install your GPU's Vulkan driver, or
Mesa >= 25 lavapipe (package mesa-vulkan-drivers) for CPU rendering, plus the Vulkan loader (libvulkan1); then rerun make setup"
  fi
  vulkan_ok || { "$PY" -c "from mopa_rl.envs.vulkan import main; raise SystemExit(main())" || true; die "Vulkan still unusable after installing lavapipe (details above)"; }
  log "Vulkan: lavapipe installed, SAPIEN can render"
}

# ManiSkill's asset folder lives in the project; folders left empty by a failed download would
# later pass ManiSkill's exists-check and fail with a misleading FileNotFoundError.
tidy_assets() {
  mkdir -p "$MS_ASSET_DIR"
  find "$MS_ASSET_DIR" -mindepth 1 -type d -empty -delete 2>/dev/null || true
}

ensure_venv
ensure_python_packages
ensure_vulkan
tidy_assets
log "ready: $("$PY" -c 'import torch, torchrl, mani_skill; print(f"torch {torch.__version__}, torchrl {torchrl.__version__}, mani_skill {mani_skill.__version__}")')"
