#!/usr/bin/env python3
"""Writes the fixtures of ednet-data's augmentation tests (crates/ednet-data/tests/augment.rs).

- colour.png: a 128 x 160 crop of the Middlebury Motorcycle left view that scikit-image ships
  (skimage.data.stereo_motorcycle), the input of every colour case;
- colour_expected.png: one band per case, stacked top to bottom: torchvision's functional
  colour ops applied to the crop as a PIL image (what AANet's RandomColor does);
- colour_cases.json: the cases, in band order, each a list of [op, factor] applied in order;
- kitti_gt.png (with --kitti-gt): a crop of a real KITTI 2015 ground-truth map (16-bit PNG,
  value = 256 x disparity, 0 = no value), for the sparse-scaling test.

Needs: pip install torch torchvision pillow scikit-image numpy
Run from the repository root: python3 scripts/make_augment_fixtures.py [--kitti-gt PATH]
"""

import argparse
import json
import pathlib

import numpy as np
import torchvision
import torchvision.transforms.functional as F
from PIL import Image
from skimage import data

OUT = pathlib.Path("crates/ednet-data/tests/fixtures/augment")
# Rows and columns of the Motorcycle left view kept: the tank, the shelves, the headlight.
CROP = (slice(100, 228), slice(320, 480))

OPS = {
    "contrast": F.adjust_contrast,
    "gamma": F.adjust_gamma,
    "brightness": F.adjust_brightness,
    "hue": F.adjust_hue,
    "saturation": F.adjust_saturation,
}

CASES = [
    [["contrast", 0.8]],
    [["contrast", 1.17]],
    [["gamma", 0.73]],
    [["gamma", 1.46]],
    [["brightness", 0.55]],
    [["brightness", 1.9]],
    [["hue", -0.1]],
    [["hue", 0.07]],
    [["saturation", 0.8]],
    [["saturation", 1.2]],
    # AANet's "all five in a random order" branch, two orders.
    [["hue", 0.05], ["contrast", 1.1], ["saturation", 0.9], ["gamma", 1.2], ["brightness", 1.3]],
    [["brightness", 0.7], ["gamma", 0.8], ["hue", -0.08], ["saturation", 1.15], ["contrast", 0.85]],
]


def apply(image, case):
    for op, factor in case:
        image = OPS[op](image, factor)
    return image


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kitti-gt", type=pathlib.Path, help="a KITTI 2015 disp_occ PNG")
    args = parser.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)

    left = data.stereo_motorcycle()[0][CROP]
    photo = Image.fromarray(np.ascontiguousarray(left))
    photo.save(OUT / "colour.png")
    bands = [np.asarray(apply(photo, case).convert("RGB")) for case in CASES]
    Image.fromarray(np.concatenate(bands, axis=0)).save(OUT / "colour_expected.png")
    meta = {
        "source": "skimage.data.stereo_motorcycle()[0][100:228, 320:480]",
        "torchvision": torchvision.__version__,
        "pillow": Image.__version__,
        "cases": CASES,
    }
    (OUT / "colour_cases.json").write_text(json.dumps(meta, indent=1) + "\n")

    if args.kitti_gt:
        gt = np.asarray(Image.open(args.kitti_gt)).astype(np.uint16)
        # The lower 192 rows (where the laser scanner has points), 512 columns from the left.
        Image.fromarray(gt[-192:, :512]).save(OUT / "kitti_gt.png")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
