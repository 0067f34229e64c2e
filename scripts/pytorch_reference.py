#!/usr/bin/env python3
"""An independent PyTorch implementation of EDNet, written from the architecture spec, that
writes reference fixtures for the Rust implementation.

It builds the network with PyTorch's module names (so its state dict has the public
checkpoint layout), fills every weight and BN running statistic with seeded random values,
runs it in eval mode on a seeded random normalised stereo pair, and writes:

  OUT/weights.pth            state dict nested under "state_dict", keys prefixed "module."
  OUT/weights.safetensors    the same tensors, flat keys
  OUT/io.safetensors         left, right (N x 3 x H x W) and pr0..pr3 (eval-mode outputs)

With --block residual it writes a fixture for one residual module (scale 1, 32 feature
channels) instead: OUT/residual_weights.safetensors and OUT/residual_io.safetensors (with
--res-type normal, the authors' normal module of EDNet-NA: OUT/normal_residual_*.safetensors).

With --block residual-train it loads OUT/residual_weights.safetensors (the residual fixture
above), runs 4 training-mode forward passes of that module on seeded batches of two 16 x 32
pairs, and writes OUT/residual_train_steps.safetensors: the inputs of each step (left0,
right0, up0, feature0, left1, ...) and every BN running statistic after the last step
(after.<key>). The weights stay as loaded, so the statistics test PyTorch's update rule
(batch mean, unbiased batch variance, momentum 0.1) applied step after step.

With --keys it writes OUT/pytorch-keys-ednet-<variant>.txt (one "key shape" line per
state-dict entry, in state-dict order) for every variant and nothing else.

Usage: python3 scripts/pytorch_reference.py --out DIR [--variant F] [--height 64 --width 128]
Needs torch and safetensors (pip install torch safetensors).
"""

import argparse
import os

import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import save_file


def conv(cin, cout, k, s):
    return nn.Sequential(nn.Conv2d(cin, cout, k, s, (k - 1) // 2, bias=True), nn.LeakyReLU(0.1, inplace=True))


def upconv(cin, cout):
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 4, 2, 1, bias=False), nn.LeakyReLU(0.1, inplace=True))


def iconv(cin, cout):
    return nn.ConvTranspose2d(cin, cout, 3, 1, 1, bias=True)


class ResBlock(nn.Module):
    def __init__(self, cin, cout, stride=1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=True)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=True)
        self.bn2 = nn.BatchNorm2d(cout)
        self.shortcut = None
        if stride != 1 or cin != cout:
            self.shortcut = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=True), nn.BatchNorm2d(cout))

    def forward(self, x):
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        skip = x if self.shortcut is None else self.shortcut(x)
        return F.relu(out + skip)


def conv_bn(cin, cout, k, s):
    return nn.Sequential(nn.Conv2d(cin, cout, k, s, (k - 1) // 2, bias=False), nn.BatchNorm2d(cout))


def convt_bn(cin, cout):
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 3, 2, 1, output_padding=1, bias=False), nn.BatchNorm2d(cout))


def correlation(left, right, levels):
    n, c, h, w = left.shape
    out = left.new_zeros(n, levels, h, w)
    for d in range(levels):
        if d == 0:
            out[:, d] = (left * right).mean(1)
        else:
            out[:, d, :, d:] = (left[:, :, :, d:] * right[:, :, :, :-d]).mean(1)
    return out


def concat_volume(left, right, levels):
    n, c, h, w = left.shape
    v = left.new_zeros(n, 2 * c, levels, h, w)
    for d in range(levels):
        if d == 0:
            v[:, :c, d] = left
            v[:, c:, d] = right
        else:
            v[:, :c, d, :, d:] = left[:, :, :, d:]
            v[:, c:, d, :, d:] = right[:, :, :, :-d]
    return v


def warp(right, disp):
    """right(y, x - d) with bilinear grid_sample, border padding, align_corners=True."""
    n, c, h, w = right.shape
    ys, xs = torch.meshgrid(torch.arange(h, dtype=right.dtype), torch.arange(w, dtype=right.dtype), indexing="ij")
    x = xs.unsqueeze(0) - disp[:, 0]
    y = ys.unsqueeze(0).expand_as(x)
    grid = torch.stack([2 * x / (w - 1) - 1, 2 * y / (h - 1) - 1], dim=3)
    return F.grid_sample(right, grid, mode="bilinear", padding_mode="border", align_corners=True)


class Attention(nn.Module):
    def __init__(self):
        super().__init__()
        self.attention_value = nn.Sequential(
            nn.Conv2d(10, 16, 1, bias=False), nn.BatchNorm2d(16), nn.ReLU(inplace=True),
            nn.Conv2d(16, 16, 3, 1, 1, bias=False), nn.BatchNorm2d(16), nn.ReLU(inplace=True),
            nn.Conv2d(16, 1, 1, bias=False), nn.Sigmoid())

    def forward(self, q):
        return self.attention_value(q)


class ResSubmodule(nn.Module):
    """attention=True: Section III-C. attention=False: the public code's 'normal' module
    (input order left, right, d, error, feature; c1 and c2 2P wide)."""

    def __init__(self, scale, feature_channels, attention=True, error_map=True):
        super().__init__()
        self.scale = scale
        self.error_map = error_map
        cin = feature_channels + 10
        p = 32
        first = p if attention else 2 * p
        if attention:
            self.attention = Attention()
        else:
            self.attention = None
        self.conv1 = conv_bn(cin, first, 3, 2)
        self.conv2 = conv_bn(first, 2 * p, 3, 1)
        self.conv3 = conv_bn(2 * p, 4 * p, 3, 2)
        self.conv4 = conv_bn(4 * p, 4 * p, 3, 1)
        self.conv5 = convt_bn(4 * p, 2 * p)
        self.conv6 = convt_bn(2 * p, p)
        self.redir1 = nn.Sequential(nn.Conv2d(cin, p, 1, bias=False))
        self.redir2 = nn.Sequential(nn.Conv2d(2 * p, 2 * p, 1, bias=False))
        self.res = nn.Conv2d(p, 1, 1, bias=False)

    def forward(self, left, right, up, feature):
        f = 2 ** self.scale
        if f > 1:
            left = F.avg_pool2d(left, f, f)
            right = F.avg_pool2d(right, f, f)
        d = up / f
        error = warp(right, d) - left if self.error_map else torch.zeros_like(left)
        if self.attention is not None:
            query = torch.cat([left, right, error, d], 1)
            x = torch.cat([feature, query], 1) * self.attention(query)
        else:
            x = torch.cat([left, right, d, error, feature], 1)
        c1 = F.relu(self.conv1(x))
        c2 = F.relu(self.conv2(c1))
        c3 = F.relu(self.conv3(c2))
        c4 = F.relu(self.conv4(c3))
        c5 = F.relu(self.conv5(c4) + self.redir2(c2))
        c6 = F.relu(self.conv6(c5) + self.redir1(x))
        return self.res(c6) * f


VARIANTS = {  # correlation, squeezed concatenation, residual, attention
    "NRS": (True, False, False, False),
    "NRCo": (False, True, False, False),
    "NR": (True, True, False, False),
    "NA": (True, True, True, False),
    "NS": (True, False, True, True),
    "F": (True, True, True, True),
}


class EDNet(nn.Module):
    def __init__(self, variant="F", max_disp=192):
        super().__init__()
        self.corr, self.squeezed, residual, attention = VARIANTS[variant]
        self.levels = max_disp // 8
        self.conv1 = conv(3, 64, 7, 2)
        self.conv2 = ResBlock(64, 128, 2)
        self.conv3 = ResBlock(128, 256, 2)
        self.conv_redir = ResBlock(256, 32)
        if self.squeezed:
            self.conv_compress = ResBlock(256, 32)
            self.conv3d = nn.Sequential(
                nn.Sequential(nn.Conv3d(64, 32, 3, 1, 1, bias=False), nn.BatchNorm3d(32)), nn.ReLU(inplace=True),
                nn.Sequential(nn.Conv3d(32, 32, 3, 1, 1, bias=False), nn.BatchNorm3d(32)), nn.ReLU(inplace=True),
                nn.Conv3d(32, 1, 3, 1, 1, bias=False))
        combined = 32 + self.levels * (int(self.corr) + int(self.squeezed))
        self.conv3_1 = ResBlock(combined, 256)
        self.conv4 = ResBlock(256, 512, 2)
        self.conv4_1 = ResBlock(512, 512)
        self.conv5 = ResBlock(512, 512, 2)
        self.conv5_1 = ResBlock(512, 512)
        self.conv6 = ResBlock(512, 1024, 2)
        self.conv6_1 = ResBlock(1024, 1024)
        self.iconv5 = iconv(1024, 512)
        self.iconv4 = iconv(768, 256)
        self.iconv3 = iconv(384, 128)
        self.iconv2 = iconv(192, 64)
        self.iconv1 = iconv(96, 32)
        self.iconv0 = iconv(19, 32)
        self.upconv5 = upconv(1024, 512)
        self.upconv4 = upconv(512, 256)
        self.upconv3 = upconv(256, 128)
        self.upconv2 = upconv(128, 64)
        self.upconv1 = upconv(64, 32)
        self.upconv0 = upconv(32, 16)
        self.disp3 = nn.Conv2d(128, 1, 3, 1, 1, bias=False)
        self.residual = residual
        if residual:
            self.res_submodule_2 = ResSubmodule(2, 64, attention)
            self.res_submodule_1 = ResSubmodule(1, 32, attention)
            self.res_submodule_0 = ResSubmodule(0, 32, attention)
        else:  # direct disparity heads, like disp3
            self.disp2 = nn.Conv2d(64, 1, 3, 1, 1, bias=False)
            self.disp1 = nn.Conv2d(32, 1, 3, 1, 1, bias=False)
            self.disp0 = nn.Conv2d(32, 1, 3, 1, 1, bias=False)

    def refine(self, scale, coarse, left, right, feature):
        if not self.residual:
            return F.relu(getattr(self, f"disp{scale}")(feature))
        up = F.interpolate(coarse, scale_factor=2, mode="bilinear", align_corners=False)
        return F.relu(up + getattr(self, f"res_submodule_{scale}")(left, right, up, feature))

    def forward(self, left, right):
        l1 = self.conv1(left)
        r1 = self.conv1(right)
        l2, r2 = self.conv2(l1), self.conv2(r1)
        l3, r3 = self.conv3(l2), self.conv3(r2)
        parts = [self.conv_redir(l3)]
        if self.corr:
            parts.append(correlation(l3, r3, self.levels))
        if self.squeezed:
            v = concat_volume(self.conv_compress(l3), self.conv_compress(r3), self.levels)
            parts.append(self.conv3d(v).squeeze(1))
        conv3_1 = self.conv3_1(torch.cat(parts, 1))
        conv4_1 = self.conv4_1(self.conv4(conv3_1))
        conv5_1 = self.conv5_1(self.conv5(conv4_1))
        conv6_1 = self.conv6_1(self.conv6(conv5_1))
        i5 = self.iconv5(torch.cat([self.upconv5(conv6_1), conv5_1], 1))
        i4 = self.iconv4(torch.cat([self.upconv4(i5), conv4_1], 1))
        i3 = self.iconv3(torch.cat([self.upconv3(i4), conv3_1], 1))
        pr3 = F.relu(self.disp3(i3))
        i2 = self.iconv2(torch.cat([self.upconv2(i3), l2], 1))
        i1 = self.iconv1(torch.cat([self.upconv1(i2), l1], 1))
        i0 = self.iconv0(torch.cat([self.upconv0(i1), left], 1))
        pr2 = self.refine(2, pr3, left, right, i2)
        pr1 = self.refine(1, pr2, left, right, i1)
        pr0 = self.refine(0, pr1, left, right, i0)
        return pr0, pr1, pr2, pr3


def randomise(module, gen):
    """Seeded weights of a realistic scale, and non-trivial BN statistics."""
    with torch.no_grad():
        for name, p in module.named_parameters():
            if p.dim() > 1:
                fan_in = p[0].numel()
                p.copy_(torch.randn(p.shape, generator=gen) * (2.0 / fan_in) ** 0.5)
            elif name.endswith("bias"):
                p.copy_(torch.randn(p.shape, generator=gen) * 0.1)
            else:
                p.copy_(1.0 + 0.1 * torch.randn(p.shape, generator=gen))
        for name, b in module.named_buffers():
            if name.endswith("running_mean"):
                b.copy_(0.1 * torch.randn(b.shape, generator=gen))
            elif name.endswith("running_var"):
                b.copy_(0.5 + torch.rand(b.shape, generator=gen))
            elif name.endswith("num_batches_tracked"):
                b.fill_(1000)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--variant", default="F")
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--block", choices=["network", "residual", "residual-train"], default="network")
    ap.add_argument("--res-type", choices=["attention", "normal"], default="attention")
    ap.add_argument("--keys", action="store_true", help="write the state-dict keys of every variant")
    ap.add_argument("--verify-export", action="store_true",
                    help="load OUT/exported.safetensors (written by the Rust test) strictly and compare outputs")
    args = ap.parse_args()
    if args.verify_export:
        from safetensors.torch import load_file
        m = EDNet(args.variant).eval()
        m.load_state_dict(load_file(os.path.join(args.out, "exported.safetensors")), strict=True)
        io = load_file(os.path.join(args.out, "io.safetensors"))
        with torch.no_grad():
            pr0 = m(io["left"], io["right"])[0]
        err = ((pr0 - io["pr0"]).norm() / io["pr0"].norm()).item()
        print(f"exported weights load strictly into PyTorch; pr0 relative L2 error {err:.3e}")
        assert err < 1e-6
        return
    os.makedirs(args.out, exist_ok=True)
    if args.keys:
        for variant in VARIANTS:
            state = EDNet(variant).state_dict()
            lines = [f"{k} {'x'.join(map(str, v.shape)) or 'scalar'}" for k, v in state.items()]
            n = sum(p.numel() for p in EDNet(variant).parameters())
            with open(os.path.join(args.out, f"pytorch-keys-ednet-{variant.lower()}.txt"), "w") as f:
                f.write("\n".join(lines) + "\n")
            print(f"EDNet-{variant}: {n} parameters, {len(state)} keys")
        return
    torch.set_num_threads(2)
    gen = torch.Generator().manual_seed(args.seed)
    h, w = args.height, args.width
    if args.block == "residual-train":
        from safetensors.torch import load_file
        m = ResSubmodule(1, 32, attention=True)
        m.load_state_dict(load_file(os.path.join(args.out, "residual_weights.safetensors")), strict=True)
        m.train()
        steps = {}
        for k in range(4):
            left = torch.randn(2, 3, 16, 32, generator=gen)
            right = torch.randn(2, 3, 16, 32, generator=gen)
            up = 2.0 + 3.0 * torch.rand(2, 1, 8, 16, generator=gen)
            feature = 0.5 + torch.randn(2, 32, 8, 16, generator=gen)
            with torch.no_grad():
                m(left, right, up, feature)
            steps.update({f"left{k}": left, f"right{k}": right, f"up{k}": up, f"feature{k}": feature})
        for name, b in m.named_buffers():
            if name.endswith("running_mean") or name.endswith("running_var"):
                steps["after." + name] = b.contiguous()
        save_file(steps, os.path.join(args.out, "residual_train_steps.safetensors"))
        print("residual training-step fixture written to", args.out)
        return
    if args.block == "residual":
        normal = args.res_type == "normal"
        m = ResSubmodule(1, 32, attention=not normal).eval()
        randomise(m, gen)
        left = torch.randn(1, 3, h, w, generator=gen)
        right = torch.randn(1, 3, h, w, generator=gen)
        up = 5.0 + 3.0 * torch.rand(1, 1, h // 2, w // 2, generator=gen)
        feature = torch.randn(1, 32, h // 2, w // 2, generator=gen)
        with torch.no_grad():
            out = m(left, right, up, feature)
        state = {k: v.contiguous() for k, v in m.state_dict().items()}
        prefix = "normal_residual" if normal else "residual"
        save_file(state, os.path.join(args.out, f"{prefix}_weights.safetensors"))
        save_file({"left": left, "right": right, "up": up, "feature": feature, "residual": out.contiguous()},
                  os.path.join(args.out, f"{prefix}_io.safetensors"))
        print("residual fixture written to", args.out)
        return
    m = EDNet(args.variant).eval()
    randomise(m, gen)
    left = torch.randn(1, 3, h, w, generator=gen)
    right = torch.roll(left, shifts=-4, dims=3) + 0.1 * torch.randn(1, 3, h, w, generator=gen)
    with torch.no_grad():
        pr0, pr1, pr2, pr3 = m(left, right)
    state = {k: v.contiguous() for k, v in m.state_dict().items()}
    # Nested and DataParallel-prefixed as real training scripts save it, with siblings.
    optimizer_like = {"state": {0: {"exp_avg": torch.zeros(3)}}, "param_groups": [{"lr": 1e-3}]}
    torch.save({"state_dict": {"module." + k: v for k, v in state.items()}, "epoch": 7,
                "optimizer": optimizer_like},
               os.path.join(args.out, "weights.pth"))
    save_file(state, os.path.join(args.out, "weights.safetensors"))
    save_file({"left": left, "right": right, "pr0": pr0, "pr1": pr1, "pr2": pr2, "pr3": pr3},
              os.path.join(args.out, "io.safetensors"))
    n = sum(p.numel() for p in m.parameters())
    print(f"EDNet-{args.variant}: {n} parameters, {len(state)} state-dict keys; "
          f"pr0 mean {pr0.mean().item():.4f} std {pr0.std().item():.4f}; written to {args.out}")


if __name__ == "__main__":
    main()
