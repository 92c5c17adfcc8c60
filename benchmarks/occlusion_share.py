"""How much occlusion the synthetic generator makes: the visible fraction of the annotated instances (BOP's
`visib_fract`) in images rendered with the default layout and with places behind others and low views.

Real cluttered scenes hide objects behind each other often (the real YCB-V frame of the reference data has
a soup can 13 % visible); uniform places on the table rarely do. Both settings render the same seed and the
same objects, so the difference is the layout's; the ratio of the shares of heavily occluded instances is
the figure to compare.

    YCB_MODELS=path/to/textured_models python benchmarks/occlusion_share.py [--images 200]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

BINS = (0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 1.01)
LAYOUTS = {  # name: (behind probability, camera elevation range in degrees)
    "default": (0.0, (15.0, 75.0)),
    "behind 0.5, elevation 10-45": (0.5, (10.0, 45.0)),
}


def visible_fractions(root: Path, split: str) -> tuple[np.ndarray, int]:
    """Every annotated instance's visible fraction in a rendered split, and the number of images."""
    fractions, images = [], 0
    for info in sorted((root / split).glob("*/scene_gt_info.json")):
        for instances in json.loads(info.read_text()).values():
            images += 1
            fractions += [instance["visib_fract"] for instance in instances]
    return np.asarray(fractions), images


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--models", default=os.environ.get("YCB_MODELS"), help="YCB textured scans [$YCB_MODELS]"
    )
    parser.add_argument("--images", type=int, default=200, help="images per layout (scenes of 100)")
    parser.add_argument("--seed", type=int, default=991)
    args = parser.parse_args()
    if not args.models:
        parser.error("--models (or YCB_MODELS): the folder of the YCB textured scans")

    import tinypose
    from training.synthesis.command import config_from_args
    from training.synthesis.generate import generate

    scenes = max(1, args.images // 100)
    base = config_from_args(
        tinypose.parse(
            ["synth", "--out", "unused", "--models", args.models, "--objects", "ycbv:2,4,5,12,14,15",
             "--workers", "2", "--objects-per-image", "3,5", "--scenes", str(scenes), "--images-per-scene",
             str(min(args.images, 100)), "--seed", str(args.seed), "--camera", "ycbv",
             "--camera-jitter", "0.2", "--model-distractors", "6", "--split", "layout", "--no-progress"]
        )
    )  # fmt: skip
    print(f"visible fraction of the annotated instances, {scenes * min(args.images, 100)} images per layout")
    header = "  ".join(
        f"[{lo:.1f},{min(hi, 1.0):.1f}{')' if hi < 1.0 else ']'}"
        for lo, hi in zip(BINS[:-1], BINS[1:], strict=True)
    )
    print(f"{'layout':<30} {'inst/img':>8}  {header}  0.1-0.3  <0.5")
    shares = {}
    for name, (behind, elevation) in LAYOUTS.items():
        scene = replace(base.scene, behind_probability=behind, camera_elevation_deg=elevation)
        with tempfile.TemporaryDirectory() as folder:
            generate(replace(base, scene=scene), folder, progress=False)
            fractions, images = visible_fractions(Path(folder), "layout")
        counts = np.histogram(fractions, bins=BINS)[0]
        heavy = float(((fractions >= 0.1) & (fractions < 0.3)).mean())
        shares[name] = heavy
        cells = "  ".join(f"{c:>9d}" for c in counts)
        under_half = float((fractions < 0.5).mean())
        print(f"{name:<30} {len(fractions) / images:8.2f}  {cells}  {heavy:7.1%}  {under_half:5.1%}")
    default, cluttered = shares.values()
    ratio = cluttered / max(default, 1e-9)
    print(f"share of instances 10-30 % visible: x{ratio:.2f} against the default layout")


if __name__ == "__main__":
    main()
