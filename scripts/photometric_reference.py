#!/usr/bin/env python3
"""A PyTorch implementation of the photometric loss, written from its definition in
docs/camera.md ("Fine-tuning without ground truth"), that writes the fixture the Rust loss is
tested against: crates/ednet-train/tests/fixtures/photometric.safetensors.

Inputs: a seeded batch of two normalised 32 x 64 pairs (smooth random textures, the right
view the left one moved by a few pixels, plus noise) and four seeded predictions (32 x 64,
16 x 32, 8 x 16, 4 x 8, in full-resolution pixels, some large enough that their warp leaves
the right view). Outputs: the loss and its gradient with respect to each prediction, with
the default constants (alpha 0.85, beta 1e-3, C1 0.01^2, C2 0.03^2) and with others
(`custom_constants`: alpha, beta, C1, C2), both with the weights 1.0, 0.8, 0.8, 0.6.

Usage: python3 scripts/photometric_reference.py [--out FILE]
Needs torch and safetensors.
"""

import argparse

import torch
import torch.nn.functional as F
from safetensors.torch import save_file

MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
WEIGHTS = [1.0, 0.8, 0.8, 0.6]


def warp(right, disparity):
    """right(u - d, v), linear along the row, border padding, pixel-exact coordinates."""
    n, _, h, w = right.shape
    xs = torch.linspace(-1.0, 1.0, w).view(1, 1, w)
    ys = torch.linspace(-1.0, 1.0, h).view(1, h, 1).expand(n, h, w)
    grid_x = xs - disparity[:, 0] * (2.0 / (w - 1))
    grid = torch.stack([grid_x, ys], dim=-1)
    return F.grid_sample(right, grid, mode="bilinear", padding_mode="border", align_corners=True)


def local_mean(x):
    return F.avg_pool2d(x, 3, stride=1, padding=1, count_include_pad=False)


def ssim(x, y, c1, c2):
    mu_x, mu_y = local_mean(x), local_mean(y)
    var_x = local_mean(x * x) - mu_x * mu_x
    var_y = local_mean(y * y) - mu_y * mu_y
    cov = local_mean(x * y) - mu_x * mu_y
    return ((2 * mu_x * mu_y + c1) * (2 * cov + c2)) / ((mu_x**2 + mu_y**2 + c1) * (var_x + var_y + c2))


def photometric_error(left, right, disparity, alpha, c1, c2):
    w = left.shape[3]
    warped = warp(right, disparity)
    structure = ((1 - ssim(left, warped, c1, c2)) / 2).clamp(0, 1)
    per_pixel = (alpha * structure + (1 - alpha) * (left - warped).abs()).mean(1, keepdim=True)
    source = torch.arange(w, dtype=torch.float32).view(1, 1, 1, w) - disparity.detach()
    inside = ((source >= 0) & (source <= w - 1)).float()
    return (per_pixel * inside).sum() / inside.sum().clamp(min=1)


def smoothness(disparity, left):
    normalised = disparity / (disparity.mean((2, 3), keepdim=True) + 1e-7)
    total = 0
    for axis in (3, 2):
        n = normalised.shape[axis]
        d = (normalised.narrow(axis, 1, n - 1) - normalised.narrow(axis, 0, n - 1)).abs()
        i = (left.narrow(axis, 1, n - 1) - left.narrow(axis, 0, n - 1)).abs().mean(1, keepdim=True)
        total = total + (d * torch.exp(-i)).mean()
    return total


def photometric_loss(predictions, left_normalised, right_normalised, alpha, beta, c1, c2):
    left = left_normalised * STD + MEAN
    right = right_normalised * STD + MEAN
    h, w = left.shape[2:]
    total = 0
    for prediction, weight in zip(predictions, WEIGHTS):
        d = F.interpolate(prediction, size=(h, w), mode="bilinear", align_corners=False)
        total = total + weight * (photometric_error(left, right, d, alpha, c1, c2) + beta * smoothness(d, left))
    return total


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="crates/ednet-train/tests/fixtures/photometric.safetensors")
    args = parser.parse_args()
    g = torch.Generator().manual_seed(7)
    n, h, w = 2, 32, 64
    coarse = torch.rand(n, 3, 8, 20, generator=g)
    scene = F.interpolate(coarse, size=(h, w + 8), mode="bilinear", align_corners=False)
    left = scene[:, :, :, 8:]
    right = scene[:, :, :, 4 : w + 4] + 0.02 * torch.randn(n, 3, h, w, generator=g)
    left_normalised = ((left - MEAN) / STD).contiguous()
    right_normalised = ((right.clamp(0, 1) - MEAN) / STD).contiguous()
    sizes = [(h, w), (h // 2, w // 2), (h // 4, w // 4), (h // 8, w // 8)]
    predictions = [(0.5 + 9.5 * torch.rand(n, 1, a, b, generator=g)).contiguous() for a, b in sizes]
    tensors = {"left": left_normalised, "right": right_normalised}
    for k, p in enumerate(predictions):
        tensors[f"pr{k}"] = p
    custom = [0.5, 0.1, 1e-3, 5e-3]
    for name, (alpha, beta, c1, c2) in [("default", (0.85, 1e-3, 0.01**2, 0.03**2)), ("custom", custom)]:
        leaves = [p.clone().requires_grad_(True) for p in predictions]
        loss = photometric_loss(leaves, left_normalised, right_normalised, alpha, beta, c1, c2)
        loss.backward()
        tensors[f"loss_{name}"] = loss.detach().reshape(1)
        for k, leaf in enumerate(leaves):
            tensors[f"grad_{name}{k}"] = leaf.grad.contiguous()
        print(f"{name}: loss {loss.item():.6f}")
    tensors["custom_constants"] = torch.tensor(custom, dtype=torch.float32)
    save_file(tensors, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
