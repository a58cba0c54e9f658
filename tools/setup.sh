#!/usr/bin/env bash
# Idempotent set-up: system libraries (apt, only when missing), a .venv, and the pinned
# Python packages. Quick when everything is already there.
#   tools/setup.sh            runtime
#   tools/setup.sh --test     runtime + test tools (and chromium, for the report's browser test)
set -euo pipefail
cd "$(dirname "$0")/.."
extras=""
[ "${1:-}" = "--test" ] && extras="[test]"

# libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libgl1: pyrender via EGL (Mesa llvmpipe)
# libosmesa6: PYOPENGL_PLATFORM=osmesa;  libusb-1.0-0: `import open3d`
apt_pkgs="libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libgl1 libosmesa6 libusb-1.0-0"
# chromium (tests only): `ugna report`'s HTML is opened headless in tests/test_report.py
[ -n "$extras" ] && apt_pkgs="$apt_pkgs chromium"
missing=""
for p in $apt_pkgs; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  echo "[setup] installing system packages:$missing"
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends $missing >/dev/null
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
stamp=".venv/.ugna-installed$extras"
hash=$(cat pyproject.toml | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$hash" ]; then
  echo "[setup] installing Python packages into .venv"
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null
  .venv/bin/python -m pip install -q -e ".$extras"
  .venv/bin/python -m pip check
  echo "$hash" > "$stamp"
else
  # the editable install can go stale if entry points change; reinstalling metadata is cheap
  :
fi
# the compiled CPU Gaussian rasteriser (seconds; where it cannot build, the PyTorch one runs)
.venv/bin/python -m backends.gaussians.native
echo "[setup] ready: .venv ($(.venv/bin/python -c 'import ugna; print("ugna", ugna.__version__)'))"
