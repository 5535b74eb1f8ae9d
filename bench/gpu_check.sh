#!/usr/bin/env bash
# klane on a GPU machine in one short run (under 5 minutes on one H100): loader frames/s and host bytes per frame,
# inference FPS at batch 1 and 8 (fp32, bf16), train steps/s, fp32 vs bf16 decoded cells changed.
#   bench/gpu_check.sh [--quick] [--data-root KLane] [--device cuda|cpu] [--epochs N]
# --quick: CPU sizes (the demo network, batches 1 and 2), to check the script itself on a laptop.
# Runs the klane of this checkout (src/ first on PYTHONPATH); see bench/gpu_check.py and docs/gpu.md.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
export PYTHONPATH="$here/../src${PYTHONPATH:+:$PYTHONPATH}"
exec python3 "$here/gpu_check.py" "$@"
