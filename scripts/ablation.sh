#!/usr/bin/env bash
# The paper's Table I: trains each ablation variant (configs/ablation/<variant>.toml, 10 Scene
# Flow epochs each), evaluates its last checkpoint on the validation split (FlyingThings3D
# TEST) with ednet-eval, and writes EPE, >1px and >3px as a Markdown table to OUT/table1.md
# (and standard output): one row per variant evaluated under OUT, this call's or an earlier
# one's, in the paper's order. A variant whose run directory already exists is resumed, so an
# interrupted ablation continues where it stopped, and variants can be run one call each.
#
# Usage: scripts/ablation.sh [--out DIR] [--variants "nrs nrco nr na ns f"] [-- ARGS...]
#   ARGS go to every ednet-train call, e.g. -- --set dataset.root=/data/sceneflow
#   Binaries: $EDNET_BIN (default target/release, built with `cargo build --release` if
#   absent). Needs python3 for the table.
set -euo pipefail
cd "$(dirname "$0")/.."
out=runs/ablation
variants="nrs nrco nr na ns f"
extra=()
while [ $# -gt 0 ]; do
  case $1 in
    --out) out=$2; shift 2 ;;
    --variants) variants=$2; shift 2 ;;
    --) shift; extra=("$@"); break ;;
    *) echo "usage: scripts/ablation.sh [--out DIR] [--variants \"nrs ...\"] [-- ednet-train args]" >&2; exit 2 ;;
  esac
done
bin=${EDNET_BIN:-target/release}
if [ ! -x "$bin/ednet-train" ] || [ ! -x "$bin/ednet-eval" ]; then
  if [ -n "${EDNET_BIN:-}" ]; then
    echo "scripts/ablation.sh: no ednet-train and ednet-eval in EDNET_BIN=$bin" >&2
    exit 1
  fi
  cargo build --release
fi
for v in $variants; do
  if [ ! -f "configs/ablation/$v.toml" ]; then
    echo "scripts/ablation.sh: unknown variant $v (configs/ablation/$v.toml does not exist)" >&2
    exit 2
  fi
done
mkdir -p "$out"
for v in $variants; do
  run="$out/$v"
  if [ -f "$run/config.toml" ]; then
    echo "== $v: resuming $run" >&2
    "$bin/ednet-train" --config "configs/ablation/$v.toml" --resume "$run" ${extra[@]+"${extra[@]}"}
  else
    echo "== $v: training into $run" >&2
    "$bin/ednet-train" --config "configs/ablation/$v.toml" --out "$run" ${extra[@]+"${extra[@]}"}
  fi
  "$bin/ednet-eval" --checkpoint "$run/checkpoints/latest" --json "$run/eval.json" > /dev/null
done
python3 - "$out" > "$out/table1.md" <<'PY'
import json, os, sys
out = sys.argv[1]
names = {"nrs": "NRS", "nrco": "NRCo", "nr": "NR", "na": "NA", "ns": "NS", "f": "F"}
cell = lambda v: "-" if v is None else f"{v:.3f}"
print("| variant | EPE (px) | >1px (%) | >3px (%) | images |")
print("| --- | --- | --- | --- | --- |")
for v in names:
    path = f"{out}/{v}/eval.json"
    if not os.path.isfile(path):
        continue
    m = json.load(open(path))
    print(f"| EDNet-{names[v]} | {cell(m['epe'])} | {cell(m['bad1'])} | {cell(m['bad3'])} | {m['images']} |")
PY
cat "$out/table1.md"
