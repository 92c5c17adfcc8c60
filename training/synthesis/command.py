"""`tinypose synth`: write a synthetic BOP dataset (YCB-V geometry or your own meshes).

Only argparse is imported here; the renderer, trimesh and OpenCV load inside `run`.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "synth",
        help="render a synthetic BOP dataset on the CPU",
        description="Render a synthetic dataset in exact BOP layout with a headless CPU rasteriser "
        "(moderngl on Mesa llvmpipe). Deterministic for a seed, whatever the number of workers.",
    )
    p.add_argument("--out", required=True, help="dataset root to write (models/, camera.json, SPLIT/...)")
    p.add_argument(
        "--objects",
        default=None,
        help="'ycbv' (all 21), 'ycbv:1,5,13', or a folder of PLY/OBJ/STL meshes (default: ycbv)",
    )
    p.add_argument(
        "--mesh-units", default=None, choices=("auto", "m", "cm", "mm"), help="units of user meshes"
    )
    p.add_argument("--symmetries", default=None, help="models_info-like JSON with symmetries of user meshes")
    p.add_argument("--scenes", type=int, default=None, help="number of scene folders")
    p.add_argument("--images-per-scene", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--workers", type=int, default=None, help="worker processes (each has its own GL context)")
    p.add_argument(
        "--camera", default=None, help="fx,fy,cx,cy,width,height (default: YCB-V's camera, 640x480)"
    )
    p.add_argument("--objects-per-image", default=None, help="MIN,MAX annotated objects per image")
    p.add_argument("--backgrounds", default=None, help="folder of background photos (else procedural only)")
    p.add_argument("--preset", default="default", choices=("default", "ci"))
    p.add_argument("--split", default=None, help="split folder name (default: train_synt, as in BOP)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing split folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def config_from_args(args: argparse.Namespace):
    """The SynthConfig of a preset with the command-line overrides applied."""
    from model.errors import ConfigError
    from training.synthesis.config import CameraConfig, preset

    config = preset(args.preset)
    for flag, attr in (
        ("objects", "objects"),
        ("mesh_units", "mesh_units"),
        ("symmetries", "symmetries_file"),
        ("scenes", "scenes"),
        ("images_per_scene", "images_per_scene"),
        ("seed", "seed"),
        ("workers", "workers"),
        ("split", "split"),
    ):
        value = getattr(args, flag)
        if value is not None:
            setattr(config, attr, value)
    if args.camera:
        parsed = CameraConfig.parse(args.camera)
        for name in ("fx", "fy", "cx", "cy", "width", "height"):
            setattr(config.camera, name, getattr(parsed, name))
    if args.objects_per_image:
        try:
            lo, hi = (int(x) for x in args.objects_per_image.split(","))
        except ValueError as err:
            raise ConfigError(f"--objects-per-image wants MIN,MAX, got {args.objects_per_image!r}") from err
        config.scene.min_objects, config.scene.max_objects = lo, hi
    if args.backgrounds:
        config.background.image_dir = args.backgrounds
    return config


def run(args: argparse.Namespace) -> int:
    from training.synthesis.generate import generate

    config = config_from_args(args)
    summary = generate(config, args.out, overwrite=args.overwrite, progress=not args.no_progress)
    print(
        f"tinypose synth: wrote {summary['images']} images to {args.out}/{summary['split']} "
        f"in {summary['seconds']:.1f} s ({summary['images_per_s']:.1f} img/s after "
        f"{summary['setup_seconds']:.1f} s "
        f"setup, {summary['workers']} worker(s))"
    )
    return 0
