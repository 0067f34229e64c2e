#!/usr/bin/env python3
"""The PyTorch side of the speed comparison: the same measurements as `ednet-bench train` and
`ednet-bench infer`, on the independent PyTorch EDNet of scripts/pytorch_reference.py.

  train: forward in training mode, the multi-scale smooth-L1 loss (each prediction bilinearly
         upsampled to the input size, valid pixels 0 < gt < 192, weights 1.0/0.8/0.8/0.6),
         backward and an Adam step (lr 1e-4).
  infer: an eval-mode forward under torch.no_grad().

Prints one table row and, with --json, writes {"median_ms", "times_ms", "peak_rss_mb", ...}
(peak RSS of this process). One measurement per process, like ednet-bench. Needs torch and
safetensors (pip install torch safetensors: scripts/pytorch_reference.py imports both).

Usage: python3 scripts/pytorch_bench.py train|infer --height H --width W [--batch N]
       [--threads 2] [--runs 5] [--warmup 1] [--json OUT]
"""

import argparse
import json
import os
import resource
import sys
import time

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from pytorch_reference import EDNet  # noqa: E402

WEIGHTS = [1.0, 0.8, 0.8, 0.6]


def inputs(n, h, w):
    gen = torch.Generator().manual_seed(0)
    left = torch.rand(n, 3, h, w, generator=gen) * 2 - 1
    right = torch.rand(n, 3, h, w, generator=gen) * 2 - 1
    gt = 1.0 + torch.arange(w, dtype=torch.float32).div(w).mul(100).expand(n, 1, h, w).contiguous()
    return left, right, gt


def loss_fn(preds, gt):
    mask = (gt > 0) & (gt < 192)
    total = 0.0
    for weight, pred in zip(WEIGHTS, preds):
        if pred.shape[-2:] != gt.shape[-2:]:
            pred = F.interpolate(pred, size=gt.shape[-2:], mode="bilinear", align_corners=False)
        total = total + weight * F.smooth_l1_loss(pred[mask], gt[mask], beta=1.0)
    return total


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("kind", choices=["train", "infer"])
    ap.add_argument("--height", type=int, required=True)
    ap.add_argument("--width", type=int, required=True)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if os.environ.get("NO_FTZ") is None:
        torch.set_flush_denormal(True)
    torch.manual_seed(0)
    model = EDNet("F")
    left, right, gt = inputs(args.batch, args.height, args.width)
    if args.kind == "train":
        model.train()
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-4, betas=(0.9, 0.999))
    else:
        model.eval()
    times = []
    for run in range(args.warmup + args.runs):
        start = time.perf_counter()
        if args.kind == "train":
            optimizer.zero_grad(set_to_none=True)
            loss = loss_fn(model(left, right), gt)
            loss.backward()
            optimizer.step()
            loss.item()
        else:
            with torch.no_grad():
                model(left, right)[0].sum().item()
        if run >= args.warmup:
            times.append((time.perf_counter() - start) * 1000.0)
    times.sort()
    median = times[len(times) // 2]
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    kind = "train step" if args.kind == "train" else "inference"
    print(f"| {kind} | {args.height} x {args.width} | batch {args.batch} | pytorch {torch.__version__} "
          f"| {args.threads} threads | median {median:.0f} ms (min {times[0]:.0f}, max {times[-1]:.0f}, "
          f"{len(times)} runs) | peak RSS {rss:.0f} MB |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"kind": kind, "height": args.height, "width": args.width, "batch": args.batch,
                       "backend": "pytorch", "threads": args.threads, "median_ms": median,
                       "times_ms": times, "peak_rss_mb": rss}, f)


if __name__ == "__main__":
    main()
