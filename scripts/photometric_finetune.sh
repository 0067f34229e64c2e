#!/usr/bin/env bash
# Photometric fine-tuning, end to end (docs/camera.md): the smoke checkpoint fine-tuned on a
# second synthetic tree's training pairs with their ground truth hidden (a two-column list),
# validated on that tree's held-out pairs (a three-column list). Reference: the same steps
# with the supervised loss on the same pairs with their ground truth.
# Usage: [BIN=target/release] [OUT=DIR] [EPOCHS=10] scripts/photometric_finetune.sh, after
# `cargo build --release --bins`; prints each run's validation records.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
B=$(realpath "${BIN:-target/release}") D=${OUT:-/tmp/photometric-check}
rm -rf $D; mkdir -p $D
s=$SECONDS
$B/ednet-train --config configs/smoke.toml --out $D/smoke --quiet
echo "smoke run: $((SECONDS-s)) s"
$B/ednet-data synth --layout sceneflow --out $D/cam --pairs 30 --height 128 --width 256 --seed 7 >/dev/null
cd $D/cam
list() { # split, columns
    find . -path "*frames_finalpass*" -path "*/$1/*" -path "*/left/*" -name "*.png" | sort | while read -r l; do
        r=${l/\/left\//\/right\/}
        d=${l/frames_finalpass/disparity}; d=${d%.png}.pfm
        if [ "$2" = 2 ]; then echo "${l#./} ${r#./}"; else echo "${l#./} ${r#./} ${d#./}"; fi
    done
}
list TRAIN 2 > $D/train2.txt; list TRAIN 3 > $D/train3.txt; list TEST 3 > $D/val.txt
cd "$repo"
wc -l $D/train2.txt $D/val.txt
cat > $D/cam.toml <<TOML
[dataset]
kind = "list"
root = "$D/cam"
train = "$D/train2.txt"
val = "$D/val.txt"

[train]
epochs = ${EPOCHS:-10}
batch_size = 2
crop = [64, 128]
seed = 0
workers = 1
threads = 2

[loss]
kind = "photometric"

[schedule]
kind = "constant"
lr = 1e-4

[validation]
every_epochs = 2
at_start = true
split = "val"

[checkpoint]
every_steps = 0
keep_last = 1

[augment]
preset = "none"
TOML
s=$SECONDS
$B/ednet-train --config $D/cam.toml --init $D/smoke/checkpoints/best --out $D/photometric --quiet
echo "photometric: $((SECONDS-s)) s"
s=$SECONDS
$B/ednet-train --config $D/cam.toml --init $D/smoke/checkpoints/best --out $D/supervised --quiet \
    --set loss.kind=supervised --set dataset.train=$D/train3.txt
echo "supervised: $((SECONDS-s)) s"
for r in photometric supervised; do
    echo "== $r: validation records (epoch 0: the smoke checkpoint)"
    grep -v '"loss"' $D/$r/metrics.jsonl
done
