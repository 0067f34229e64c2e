#!/usr/bin/env bash
# Same-moment comparison of ednet-bench (burn-flex) and scripts/pytorch_bench.py (PyTorch CPU):
# the two alternate, ROUNDS times per measurement, so that a busy or throttled machine slows
# both alike. Prints one table row per measurement: the median over rounds of each side's
# per-process median, their ratio, and each side's peak RSS.
#
# Usage: scripts/bench_vs_pytorch.sh [ROUNDS]   (default 3; needs `cargo build --release`
#        and python3 with torch; EDNET_BENCH=PATH times another ednet-bench binary)
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
bench=${EDNET_BENCH:-target/release/ednet-bench}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
row() { # kind height width batch
  local kind=$1 h=$2 w=$3 b=$4 sub=$1
  [ "$kind" = infer ] || sub=train
  for r in $(seq "$rounds"); do
    "$bench" "$sub" --height "$h" --width "$w" --batch "$b" --runs 3 --json "$out/ours-$r.json" > /dev/null
    python3 scripts/pytorch_bench.py "$sub" --height "$h" --width "$w" --batch "$b" --runs 3 \
      --json "$out/torch-$r.json" > /dev/null
  done
  python3 - "$out" "$rounds" "$kind" "$h" "$w" "$b" <<'PY'
import json, statistics, sys
out, rounds, kind, h, w, b = sys.argv[1:]
load = lambda side: [json.load(open(f"{out}/{side}-{r}.json")) for r in range(1, int(rounds) + 1)]
ours, torch = load("ours"), load("torch")
med = lambda runs: statistics.median(r["median_ms"] for r in runs)
rss = lambda runs: max(r["peak_rss_mb"] for r in runs)
name = "training step" if kind == "train" else "inference"
print(f"| {name} {h} x {w}, batch {b} | {med(ours):,.0f} ms | {med(torch):,.0f} ms | "
      f"{med(ours) / med(torch):.2f} | {rss(ours):,.0f} MB | {rss(torch):,.0f} MB |")
PY
}
echo "| measurement (2 threads) | EDNet on Burn (flex) | PyTorch | ratio | peak RSS ours | peak RSS PyTorch |"
echo "| --- | --- | --- | --- | --- | --- |"
row train 320 640 1
row infer 384 1280 1
