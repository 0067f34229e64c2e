#!/usr/bin/env python3
"""Runs exported EDNet ONNX files and compares them with our own predictions.

Each --case is MODEL,LEFT,RIGHT,EXPECTED,HEIGHT,WIDTH. LEFT and RIGHT are the network's
float32 inputs ([1, 3, H, W], raw little-endian `.f32`, as ednet-infer feeds the network)
or the views themselves (`.png`, ImageNet-normalised here as ednet-infer does: (v / 255 -
mean) / std in float32); EXPECTED is our prediction, raw `.f32` ([1, H, W]) or the `.pfm`
ednet-infer wrote. For every case the model is checked with onnx.checker, run
with the chosen runtime on its CPU device, and one JSON line is printed:
{"model": ..., "relative_l2": ||onnx - ours|| / ||ours||, "max_abs": ..., "ms": ...}
(ms: the median of --repeat timed runs after one warm-up run).

Runtimes: onnxruntime (CPUExecutionProvider) and openvino (CPU plugin, f32 inference
precision, latency hint), both with --threads threads.
"""

import argparse
import json
import statistics
import sys
import time

import numpy as np


IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def read_pfm(path):
    """A one-channel PFM as rows top to bottom (the file stores them bottom to top)."""
    with open(path, "rb") as f:
        if f.readline().strip() != b"Pf":
            sys.exit(f"{path}: not a one-channel PFM")
        width, height = map(int, f.readline().split())
        scale = float(f.readline())
        dtype = "<f4" if scale < 0 else ">f4"
        data = np.fromfile(f, dtype=dtype, count=width * height)
    return np.flipud(data.reshape(height, width)).astype(np.float32)


def load(path, shape):
    if path.endswith(".png"):
        from PIL import Image

        rgb = np.asarray(Image.open(path).convert("RGB"), dtype=np.float32)
        planar = ((rgb / np.float32(255.0) - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)
        return np.ascontiguousarray(planar, dtype=np.float32).reshape(shape)
    if path.endswith(".pfm"):
        return read_pfm(path).reshape(shape)
    data = np.fromfile(path, dtype="<f4")
    if data.size != int(np.prod(shape)):
        sys.exit(f"{path}: {data.size} floats, expected {shape}")
    return data.reshape(shape)


def onnxruntime_session(model, threads):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
    return lambda left, right: session.run(["disparity"], {"left": left, "right": right})[0]


def openvino_session(model, threads):
    import openvino as ov

    core = ov.Core()
    compiled = core.compile_model(
        model,
        "CPU",
        {
            "INFERENCE_NUM_THREADS": threads,
            "PERFORMANCE_HINT": "LATENCY",
            "INFERENCE_PRECISION_HINT": "f32",
        },
    )
    request = compiled.create_infer_request()

    def run(left, right):
        request.infer({"left": left, "right": right})
        return request.get_tensor("disparity").data.copy()

    return run


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", action="append", required=True)
    parser.add_argument("--runtime", choices=["onnxruntime", "openvino"], default="onnxruntime")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args()
    try:
        import onnx
    except ImportError:
        sys.exit("python3 has no `onnx` module: pip install onnx onnxruntime")
    open_session = {"onnxruntime": onnxruntime_session, "openvino": openvino_session}[args.runtime]
    for case in args.case:
        model, left, right, expected, height, width = case.split(",")
        height, width = int(height), int(width)
        onnx.checker.check_model(onnx.load(model), full_check=True)
        try:
            run = open_session(model, args.threads)
        except ImportError as e:
            sys.exit(f"python3 has no `{e.name}` module: pip install {e.name}")
        inputs = [load(p, (1, 3, height, width)) for p in (left, right)]
        ours = load(expected, (1, height, width)).astype(np.float64)
        theirs = run(*inputs)
        times = []
        for _ in range(args.repeat):
            start = time.perf_counter()
            theirs = run(*inputs)
            times.append(1000 * (time.perf_counter() - start))
        if theirs.shape != ours.shape:
            sys.exit(f"{model}: output shape {theirs.shape}, expected {ours.shape}")
        difference = theirs.astype(np.float64) - ours
        result = {
            "model": model,
            "relative_l2": float(np.linalg.norm(difference) / np.linalg.norm(ours)),
            "max_abs": float(np.abs(difference).max()),
            "ms": statistics.median(times),
        }
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
