#!/usr/bin/env bash
# Same-moment comparison of ednet-bench (burn-flex) with scripts/pytorch_bench.py (PyTorch CPU)
# and, for inference, scripts/onnx_bench.py (the same PyTorch network exported to ONNX, run by
# ONNX Runtime's CPU provider and by OpenVINO's CPU plugin: 2 inference threads, the latency
# hint, f32 inference precision): the sides alternate process by process, ROUNDS times per
# measurement, so that a busy or throttled machine slows all alike. Prints one table row per
# measurement and anchor: the median over rounds of each side's per-process median (of 3
# runs), the median over rounds of the per-round ratio with its range, and peak RSS.
#
# Usage: scripts/bench_vs_pytorch.sh [ROUNDS]   (default 5; needs `cargo build --release`
#        and python3 with torch, safetensors, onnx, onnxscript, onnxruntime and openvino;
#        EDNET_BENCH=PATH times another ednet-bench binary; NO_ONNX=1 skips ONNX Runtime and
#        OpenVINO, NO_OPENVINO=1 OpenVINO alone)
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-5}
bench=${EDNET_BENCH:-target/release/ednet-bench}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
onnx=$([ -z "${NO_ONNX:-}" ] && echo 1 || echo "")
openvino=$([ -n "$onnx" ] && [ -z "${NO_OPENVINO:-}" ] && echo 1 || echo "")

row() { # kind height width batch
  local kind=$1 h=$2 w=$3 b=$4 model="$out/ednet-$2x$3.onnx"
  local anchors=torch
  if [ "$kind" = infer ] && [ -n "$onnx" ]; then
    python3 scripts/onnx_bench.py export --height "$h" --width "$w" --out "$model" 2> "$out/export.log" ||
      { echo "ONNX export failed:" >&2; tail -5 "$out/export.log" >&2; exit 1; }
    anchors="torch onnx"
    [ -n "$openvino" ] && anchors="$anchors openvino"
  fi
  for r in $(seq "$rounds"); do
    "$bench" "$kind" --height "$h" --width "$w" --batch "$b" --threads 2 --runs 3 --json "$out/ours-$r.json" > /dev/null
    python3 scripts/pytorch_bench.py "$kind" --height "$h" --width "$w" --batch "$b" --runs 3 \
      --json "$out/torch-$r.json" > /dev/null
    if [[ $anchors == *onnx* ]]; then
      python3 scripts/onnx_bench.py infer --model "$model" --runs 3 --json "$out/onnx-$r.json" > /dev/null
    fi
    if [[ $anchors == *openvino* ]]; then
      python3 scripts/onnx_bench.py infer --runtime openvino --model "$model" --runs 3 \
        --json "$out/openvino-$r.json" > /dev/null
    fi
  done
  for anchor in $anchors; do
    python3 - "$out" "$rounds" "$kind" "$h" "$w" "$b" "$anchor" <<'PY'
import json, statistics, sys
out, rounds, kind, h, w, b, anchor = sys.argv[1:]
load = lambda side: [json.load(open(f"{out}/{side}-{r}.json")) for r in range(1, int(rounds) + 1)]
ours, theirs = load("ours"), load(anchor)
ms = lambda runs: [r["median_ms"] for r in runs]
ratios = [a / t for a, t in zip(ms(ours), ms(theirs))]
rss = lambda runs: max(r["peak_rss_mb"] for r in runs)
name = "training step" if kind == "train" else "inference"
label = {"torch": "PyTorch", "onnx": "ONNX Runtime", "openvino": "OpenVINO (f32)"}[anchor]
print(f"| {name} {h} x {w}, batch {b} | {label} | {statistics.median(ms(ours)):,.0f} ms | "
      f"{statistics.median(ms(theirs)):,.0f} ms | {statistics.median(ratios):.2f} "
      f"({min(ratios):.2f}-{max(ratios):.2f}) | {rss(ours):,.0f} / {rss(theirs):,.0f} MB |")
PY
  done
}
echo "| measurement (2 threads, $rounds rounds) | anchor | EDNet on Burn (flex) | anchor | ratio: median (range) | peak RSS ours / anchor |"
echo "| --- | --- | --- | --- | --- | --- |"
row train 320 640 1
row infer 384 1280 1
