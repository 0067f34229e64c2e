#!/usr/bin/env python3
"""The ONNX Runtime side of the inference comparison: the independent PyTorch EDNet-F of
scripts/pytorch_reference.py exported to ONNX (opset 17, eval mode, the full-resolution
disparity as the one output) and run by ONNX Runtime's CPU provider.

  export: writes the ONNX file for one input size (not timed).
  infer:  loads it and times inference like `ednet-bench infer` (median of --runs after
          --warmup), with the process's peak RSS.

Usage: python3 scripts/onnx_bench.py export --height H --width W --out FILE.onnx
       python3 scripts/onnx_bench.py infer --model FILE.onnx [--threads 2] [--runs 5]
       [--warmup 1] [--json OUT]
(pip install torch safetensors onnx onnxscript onnxruntime; openvino for --runtime openvino)
"""

import argparse
import json
import os
import resource
import sys
import time


def export(args):
    import torch

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from pytorch_reference import EDNet

    class FullResolution(torch.nn.Module):
        def __init__(self):
            super().__init__()
            torch.manual_seed(0)
            self.net = EDNet("F").eval()

        def forward(self, left, right):
            return self.net(left, right)[0]

    left = torch.rand(1, 3, args.height, args.width) * 2 - 1
    right = torch.rand(1, 3, args.height, args.width) * 2 - 1
    with torch.no_grad():
        torch.onnx.export(FullResolution().eval(), (left, right), args.out, opset_version=17,
                          input_names=["left", "right"], output_names=["disparity"],
                          dynamo=False)


def onnxruntime_runner(model, threads):
    """ONNX Runtime's CPU provider on `threads` threads: (run(feeds), input shape, version)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.add_session_config_entry("session.set_denormal_as_zero", "1")
    session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
    shape = session.get_inputs()[0].shape
    return (lambda feeds: session.run(None, feeds)[0]), shape, f"onnxruntime {ort.__version__}"


def openvino_runner(model, threads):
    """OpenVINO's CPU plugin: `threads` inference threads, the latency hint, f32 precision
    (no bf16 or f16 execution, whatever the CPU has)."""
    import openvino as ov

    core = ov.Core()
    compiled = core.compile_model(model, "CPU", {
        "INFERENCE_NUM_THREADS": threads,
        "PERFORMANCE_HINT": "LATENCY",
        "INFERENCE_PRECISION_HINT": "f32",
    })
    request = compiled.create_infer_request()
    shape = list(compiled.inputs[0].shape)

    def run(feeds):
        request.infer(feeds)
        return request.get_output_tensor(0).data

    return run, shape, f"openvino {ov.__version__}"


def infer(args):
    import numpy as np

    runner = {"onnxruntime": onnxruntime_runner, "openvino": openvino_runner}[args.runtime]
    run_model, shape, version = runner(args.model, args.threads)
    rng = np.random.default_rng(0)
    feeds = {name: (rng.random(shape, dtype=np.float32) * 2 - 1) for name in ("left", "right")}
    times = []
    for run in range(args.warmup + args.runs):
        start = time.perf_counter()
        float(run_model(feeds).sum())
        if run >= args.warmup:
            times.append((time.perf_counter() - start) * 1000.0)
    times.sort()
    median = times[len(times) // 2]
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"| inference | {shape[2]} x {shape[3]} | {version} | "
          f"{args.threads} threads | median {median:.0f} ms (min {times[0]:.0f}, max "
          f"{times[-1]:.0f}, {len(times)} runs) | peak RSS {rss:.0f} MB |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"kind": "inference", "height": shape[2], "width": shape[3], "batch": 1,
                       "backend": args.runtime, "version": version, "threads": args.threads, "median_ms": median,
                       "times_ms": times, "peak_rss_mb": rss}, f)


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="command", required=True)
    e = sub.add_parser("export")
    e.add_argument("--height", type=int, required=True)
    e.add_argument("--width", type=int, required=True)
    e.add_argument("--out", required=True)
    i = sub.add_parser("infer")
    i.add_argument("--model", required=True)
    i.add_argument("--runtime", choices=["onnxruntime", "openvino"], default="onnxruntime")
    i.add_argument("--threads", type=int, default=2)
    i.add_argument("--runs", type=int, default=5)
    i.add_argument("--warmup", type=int, default=1)
    i.add_argument("--json")
    args = ap.parse_args()
    export(args) if args.command == "export" else infer(args)


if __name__ == "__main__":
    main()
