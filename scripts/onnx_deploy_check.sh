#!/usr/bin/env bash
# The ONNX export end to end at a deployment size: a checkpoint (WEIGHTS, default a fresh
# smoke run), the fixture's real pair upscaled (bicubic) and cropped to HEIGHT x WIDTH,
# ednet-infer's prediction of it, ednet-export's file of the same checkpoint, then ROUNDS
# alternating rounds of our inference (ednet-bench infer), ONNX Runtime and OpenVINO on that
# file: each runtime's agreement with ednet-infer (relative L2) and its median time.
#
#   cargo build --release && pip install onnx onnxruntime openvino pillow numpy
#   scripts/onnx_deploy_check.sh [ROUNDS]   # HEIGHT=384 WIDTH=1280 THREADS=2 BIN=target/release
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
height=${HEIGHT:-384}
width=${WIDTH:-1280}
threads=${THREADS:-2}
work=${WORK:-$(mktemp -d)}
bin=${BIN:-target/release}
weights=${WEIGHTS:-}
if [ -z "$weights" ]; then
    "$bin/ednet-train" --config configs/smoke.toml --out "$work/smoke" --progress quiet
    weights="$work/smoke/checkpoints/best"
fi
python3 - "$work" "$height" "$width" <<'PY'
import sys
from PIL import Image

work, height, width = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
for side in ("left", "right"):
    image = Image.open(f"tests/fixtures/real-pair/{side}.png").convert("RGB")
    scale = max(width / image.width, height / image.height)
    size = (round(image.width * scale), round(image.height * scale))
    image.resize(size, Image.BICUBIC).crop((0, 0, width, height)).save(f"{work}/{side}.png")
PY
"$bin/ednet-infer" --weights "$weights" --left "$work/left.png" --right "$work/right.png" \
    --out "$work/pred" --threads "$threads"
"$bin/ednet-export" --weights "$weights" --out "$work/ednet.onnx" --height "$height" \
    --width "$width"
case="$work/ednet.onnx,$work/left.png,$work/right.png,$work/pred.pfm,$height,$width"
for round in $(seq "$rounds"); do
    "$bin/ednet-bench" infer --height "$height" --width "$width" --threads "$threads" \
        --runs 3 --json "$work/ours.json" >/dev/null
    echo "round $round ours: $(cat "$work/ours.json")"
    for runtime in onnxruntime openvino; do
        echo "round $round $runtime: $(python3 scripts/onnx_check.py --runtime "$runtime" \
            --threads "$threads" --repeat 3 --case "$case")"
    done
done
