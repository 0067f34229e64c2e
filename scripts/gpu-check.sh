#!/usr/bin/env bash
# One prepared check of the GPU path, for a machine with a GPU (or, with --small, for
# lavapipe, Mesa's software Vulkan device, to know that the script works):
#   1. builds the GPU features it can: wgpu + vulkan always; cuda only where its build can
#      download LLVM (a GPU machine may have no internet: then cuda is skipped with a line);
#   2. runs the GPU suite (tests named gpu: every variant's forward, a training step with its
#      gradients and Adam update, data-parallel handles, the CLI end to end) against
#      burn-flex, on each backend built;
#   3. times inference at 384 x 1280 and 576 x 960 and a training step at 320 x 640, batch 8
#      (and with train.devices = 2 when two GPUs exist) with ednet-bench;
#   4. writes everything as one JSON object (default gpu-check.json).
# Usage: scripts/gpu-check.sh [--small] [--dev] [--out FILE]
#   --small: 64 x 128 inputs, batch 1, 2 timed runs (lavapipe is ~1000x slower than a GPU).
#   --dev:   use the test build's profile instead of release (what `cargo test --features
#            wgpu` compiles; timings are then not for reporting).
set -uo pipefail
cd "$(dirname "$0")/.."

small=0
out=gpu-check.json
profile=(--release)
bin=target/release
while [ $# -gt 0 ]; do
    case "$1" in
        --small) small=1 ;;
        --dev) profile=(); bin=target/debug ;;
        --out) out="$2"; shift ;;
        *) echo "usage: $0 [--small] [--dev] [--out FILE]" >&2; exit 2 ;;
    esac
    shift
done
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/ednet-gpu-check}"
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
work=$(mktemp -d)
log() { echo "gpu-check: $*" >&2; }

# lavapipe cannot run the vulkan feature's SPIR-V shaders (it crashes in
# vkCreateComputePipelines), and with that feature wgpu would pick SPIR-V too: on a
# software device only the wgpu feature is built.
# Without vulkaninfo (package vulkan-tools), a machine with neither an NVIDIA device node nor
# a DRM render node has no hardware GPU either: only a software device can be there.
software=0
if command -v vulkaninfo >/dev/null; then
    if vulkaninfo --summary 2>/dev/null | grep -q "PHYSICAL_DEVICE_TYPE_CPU" \
        && ! vulkaninfo --summary 2>/dev/null | grep -qE "PHYSICAL_DEVICE_TYPE_(DISCRETE|INTEGRATED)_GPU"; then
        software=1
    fi
elif ! compgen -G "/dev/nvidia[0-9]*" >/dev/null && ! compgen -G "/dev/dri/renderD*" >/dev/null; then
    software=1
fi
[ "$software" = 1 ] && log "no hardware GPU found: a software Vulkan device (e.g. lavapipe) is assumed"
if [ "$software" = 1 ]; then features=wgpu; backends="wgpu"; else features=vulkan; backends="wgpu vulkan"; fi
log "building the $features feature (${profile[*]:-dev profile})"
if ! cargo build "${profile[@]}" --workspace --features "$features" >"$work/build.log" 2>&1; then
    tail -30 "$work/build.log" >&2; log "the $features build failed"; exit 1
fi

cuda="skipped"
if command -v nvidia-smi >/dev/null; then
    log "trying the cuda feature (its build downloads LLVM once)"
    if timeout 300 cargo build "${profile[@]}" --workspace --features cuda >"$work/cuda.log" 2>&1; then
        cuda="built"; backends="$backends cuda"
    else
        log "cuda skipped: its build failed (no internet for the LLVM download?); see the last lines:"
        tail -5 "$work/cuda.log" >&2
        cuda="build failed"
    fi
    # The binary now in target/release is the cuda build or the failed attempt left the
    # previous one; rebuild the main feature set so that the timings below use it.
    cargo build "${profile[@]}" --workspace --features "$features" >/dev/null 2>&1
fi

suites=""
# The tests too slow for a software device are ignored by default; a GPU runs them too.
ignored=(--include-ignored)
[ "$small" = 1 ] && ignored=()
for backend in $backends; do
    f=$features; [ "$backend" = cuda ] && f=cuda
    log "GPU suite on $backend"
    if EDNET_REQUIRE_GPU=1 EDNET_GPU_BACKEND=$backend \
        cargo test "${profile[@]}" --workspace --features "$f" --test gpu -- "${ignored[@]}" \
        >"$work/suite-$backend.log" 2>&1; then
        result=passed
    else
        result=failed; tail -40 "$work/suite-$backend.log" >&2
    fi
    log "GPU suite on $backend: $result"
    suites="$suites${suites:+, }\"$backend\": \"$result\""
done

if [ "$small" = 1 ]; then
    sizes_infer="64x128"; train_size="64x128"; train_batch=1; runs=2
else
    sizes_infer="384x1280 576x960"; train_size="320x640"; train_batch=8; runs=5
fi
gpus=$(command -v nvidia-smi >/dev/null && nvidia-smi -L 2>/dev/null | wc -l || echo 1)
timings=""
bench() {
    local name=$1; shift
    if "$bin/ednet-bench" "$@" --runs "$runs" --json "$work/$name.json" >&2 2>"$work/$name.err"; then
        timings="$timings${timings:+, }$(cat "$work/$name.json")"
    else
        log "$name failed"
    fi
    cat "$work/$name.err" >&2
}
for backend in $backends; do
    for size in $sizes_infer; do
        bench "infer-$backend-$size" infer --backend "$backend" --height "${size%x*}" --width "${size#*x}"
    done
    bench "train-$backend" train --backend "$backend" --height "${train_size%x*}" --width "${train_size#*x}" --batch "$train_batch"
done
if [ "$gpus" -ge 2 ]; then
    log "two GPUs: a data-parallel smoke run (train.devices = 2)"
    if "$bin/ednet-train" --config configs/smoke.toml --out "$work/dp" --backend "${backends%% *}" \
        --set train.devices=2 --set train.max_steps=4 --progress quiet >&2; then dp=passed; else dp=failed; fi
else
    dp="skipped (one GPU)"
fi

# The adapter the benchmarks ran on, as they print it ("wgpu: running on NAME (TYPE, ...)").
device=$(cat "$work"/*.err 2>/dev/null | grep -m1 -o "running on .*" | sed 's/^running on //; s/"/\\"/g')
[ -z "$device" ] && device=$(vulkaninfo --summary 2>/dev/null | grep -m1 deviceName | sed 's/.*= //')
[ -z "$device" ] && device=$(nvidia-smi -L 2>/dev/null | head -1)
[ -z "$device" ] && device=unknown
cat >"$out" <<EOF
{"device": "$device", "small": $small, "features": "$features", "cuda": "$cuda",
 "suites": {$suites}, "data_parallel": "$dp",
 "timings": [$timings]}
EOF
log "wrote $out"
