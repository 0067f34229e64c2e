#!/usr/bin/env python3
"""Checks a point cloud written by `ednet-infer --ply` with an independent reader (plyfile):
every vertex equals the point recomputed here from PREFIX.pfm and the calibration file
(1e-5 relative), in row order, with the left view's colour; the vertex count equals the
count of pixels with a depth (d + doffs > 0) under --max-depth, on the --step grid.

Usage: python3 scripts/check_point_cloud.py PREFIX CALIB LEFT.png [--max-depth Z] [--step N]
Needs numpy, plyfile and Pillow. Without --lr-check runs only (a masked cloud has fewer
points). Exits 1 on the first mismatch.
"""

import argparse
import re
import sys

import numpy as np
from PIL import Image
from plyfile import PlyData


def read_pfm(path):
    with open(path, "rb") as f:
        kind = f.readline().strip()
        if kind != b"Pf":
            sys.exit(f"{path}: not a one-channel PFM")
        width, height = map(int, f.readline().split())
        scale = float(f.readline())
        data = np.frombuffer(f.read(), dtype="<f4" if scale < 0 else ">f4")
    # PFM rows run bottom to top.
    return data.reshape(height, width)[::-1].astype(np.float64)


def numbers(text, key, count):
    for line in text.splitlines():
        if re.match(rf"^\s*{re.escape(key)}\s*[:=]", line):
            values = re.split(r"[\s\[\];]+", line.split(key, 1)[1].lstrip(":= ").strip())
            values = [float(v) for v in values if v]
            if len(values) != count:
                sys.exit(f"{key}: {len(values)} numbers")
            return values
    sys.exit(f"no {key}")


def calibration(path):
    text = open(path).read()
    if "cam0=" in text and "baseline=" in text:
        cam0 = numbers(text, "cam0", 9)
        return cam0[0], cam0[2], cam0[5], numbers(text, "baseline", 1)[0], numbers(text, "doffs", 1)[0]
    left, right = ("P_rect_02", "P_rect_03") if "P_rect_02:" in text else ("P2", "P3")
    p2, p3 = numbers(text, left, 12), numbers(text, right, 12)
    return p2[0], p2[2], p2[6], (p2[3] - p3[3]) / p2[0], 0.0


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("prefix")
    parser.add_argument("calib")
    parser.add_argument("left")
    parser.add_argument("--max-depth", type=float)
    parser.add_argument("--step", type=int, default=1)
    args = parser.parse_args()
    f, cx, cy, baseline, doffs = calibration(args.calib)
    d = read_pfm(args.prefix + ".pfm")
    colours = np.asarray(Image.open(args.left).convert("RGB"))
    vertices = PlyData.read(args.prefix + ".ply")["vertex"]
    got = np.stack([vertices["x"], vertices["y"], vertices["z"]], axis=1).astype(np.float64)
    got_colours = np.stack([vertices["red"], vertices["green"], vertices["blue"]], axis=1)
    v, u = np.mgrid[0 : d.shape[0] : args.step, 0 : d.shape[1] : args.step]
    shifted = d[v, u] + doffs
    valid = np.isfinite(shifted) & (shifted > 0)
    z = np.where(valid, f * baseline / np.where(valid, shifted, 1.0), np.inf)
    if args.max_depth is not None:
        valid &= z <= args.max_depth
    u, v, z = u[valid], v[valid], z[valid]
    expected = np.stack([(u - cx) * z / f, (v - cy) * z / f, z], axis=1)
    if len(got) != len(expected):
        sys.exit(f"{len(got)} vertices, {len(expected)} pixels with a depth")
    if len(got) == 0:
        sys.exit("no vertex to compare (is --max-depth in the calibration's unit?)")
    error = np.abs(got - expected) / np.maximum(np.abs(expected), 1e-3)
    if error.max() > 1e-5:
        i = int(np.argmax(error.max(axis=1)))
        sys.exit(f"vertex {i}: {got[i]} vs {expected[i]} (relative {error.max():.2e})")
    if not np.array_equal(got_colours, colours[v, u]):
        sys.exit("colours differ from the left view")
    print(f"{len(got)} vertices equal the points recomputed from {args.prefix}.pfm and {args.calib}")


if __name__ == "__main__":
    main()
