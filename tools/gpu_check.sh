#!/usr/bin/env bash
# The device checks of issue 18 on a CUDA machine: GPU facts, the quick pipeline, the
# benchmarks under tools/ with --device cuda, and the default `ugna train --renderer nerf-h`
# (target: <= 5 min), each with its wall time. It sets up nothing:
#
#   Python: $PYTHON if set, else .venv/bin/python if it exists, else `python` on PATH. That
#   interpreter must already have ugna installed (tools/setup.sh) with a CUDA build of torch
#   (tools/setup.sh pins a CPU build; install the CUDA wheel of the same version over it).
#
#   tools/gpu_check.sh [OUT]     OUT: where logs and runs go (default: a new temp folder)
#
# Runs use a fresh UGNA_CACHE under OUT (the default world and renderer fits are made there,
# so their times are in the numbers). Exits 1 at once without nvidia-smi or without CUDA in
# torch; otherwise runs every step, prints a summary of wall times and exits 1 if any failed.
# The GL benchmarks (bench_mesh, bench_render) time OpenGL drawing on the CPU: not run here.
set -uo pipefail
cd "$(dirname "$0")/.."

if [ -n "${PYTHON:-}" ]; then PY="$PYTHON"
elif [ -x .venv/bin/python ]; then PY=.venv/bin/python
else PY=python
fi
OUT="${1:-$(mktemp -d /tmp/ugna-gpu-check.XXXXXX)}"
mkdir -p "$OUT"
export UGNA_CACHE="$OUT/cache"

die() { echo "[gpu_check] $*" >&2; exit 1; }

command -v nvidia-smi >/dev/null 2>&1 || die "no nvidia-smi on PATH: this is not a CUDA machine"
echo "[gpu_check] python: $PY; output: $OUT"
nvidia-smi --query-gpu=index,name,memory.total,driver_version,compute_cap --format=csv \
  || die "nvidia-smi failed: no usable NVIDIA GPU"
"$PY" - <<'EOF' || die "torch sees no CUDA device (CPU-only torch build, or no driver access); see the header of this script"
import sys
import torch
if not torch.cuda.is_available():
    sys.exit(1)
p = torch.cuda.get_device_properties(0)
print(f"[gpu_check] torch {torch.__version__}, CUDA {torch.version.cuda}, "
      f"{torch.cuda.device_count()} device(s); cuda:0 {p.name}, {p.total_memory / 2**30:.1f} GiB, "
      f"bf16 {'yes' if torch.cuda.is_bf16_supported() else 'no (float16 autocast)'}")
EOF
"$PY" -c "import ugna" 2>/dev/null || die "$PY cannot import ugna (run tools/setup.sh first)"

SUMMARY=()
FAILED=0
step() {  # step LABEL COMMAND...: run it, log to OUT/LABEL.log, print its wall time
  local label="$1"; shift
  echo "[gpu_check] == $label: $*"
  local t0 t1 rc
  t0=$(date +%s.%N)
  "$@" 2>&1 | tee "$OUT/$label.log"
  rc=${PIPESTATUS[0]}
  t1=$(date +%s.%N)
  local wall
  wall=$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }')
  echo "[gpu_check] $label: wall ${wall} s, exit $rc"
  SUMMARY+=("$(printf '%-18s %10s s   exit %s' "$label" "$wall" "$rc")")
  [ "$rc" -eq 0 ] || FAILED=1
}

step quick-train "$PY" -m ugna train --preset quick --renderer nerf-h --device cuda \
  --out "$OUT/run-quick"
step bench-vpr "$PY" tools/bench_vpr.py --device cuda --presets default,paper --sizes 224 \
  --batch 32 --steps 5
step bench-ue "$PY" tools/bench_ue.py --device cuda --renderers nerf-h,gaussians
step bench-nerf "$PY" tools/bench_nerf.py --device cuda --budget 60 --out "$OUT/bench-nerf"
step bench-gaussians "$PY" tools/bench_gaussians.py --device cuda --budget 60 \
  --out "$OUT/bench-gaussians"
step default-train "$PY" -m ugna train --renderer nerf-h --device cuda --out "$OUT/run-default"

echo "[gpu_check] summary (wall times; default-train target: <= 300 s):"
printf '  %s\n' "${SUMMARY[@]}"
[ "$FAILED" -eq 0 ] || die "some steps failed: see $OUT/*.log"
