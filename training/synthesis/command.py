"""`tinypose synth`: write a synthetic BOP dataset (YCB-V geometry or your own meshes).

Only argparse is imported here; the renderer, trimesh and OpenCV load inside `run`.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from training.synthesis.config import SynthConfig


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
        "--models",
        default=None,
        metavar="DIR",
        help="textured object models: a BOP models folder (models_info.json + obj_NNNNNN.ply with texture "
        "or vertex colours) or one folder per object holding a scan (e.g. the YCB Google-16k textured.obj); "
        "--objects ycbv:ID,... picks the annotated ones, the rest appear as unannotated distractors",
    )
    p.add_argument(
        "--appearance",
        default=None,
        choices=("auto", "procedural"),
        help="auto: each model's own texture or vertex colours (procedural where it has none); "
        "procedural: paint every model with procedural colours",
    )
    p.add_argument("--texture-size", type=int, default=None, help="longest texture side kept (default 1024)")
    p.add_argument(
        "--mesh-units", default=None, choices=("auto", "m", "cm", "mm"), help="units of user meshes"
    )
    p.add_argument("--symmetries", default=None, help="models_info-like JSON with symmetries of user meshes")
    p.add_argument("--scenes", type=int, default=None, help="number of scene folders")
    p.add_argument("--images-per-scene", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--workers", type=int, default=None, help="worker processes (each has its own GL context)")
    p.add_argument(
        "--camera",
        default=None,
        help="fx,fy,cx,cy,width,height, or ycbv (the default: YCB-V's camera, 640x480)",
    )
    p.add_argument(
        "--camera-jitter",
        type=float,
        default=None,
        metavar="F",
        help="per-image focal change, uniform in [1 - F, 1 + F] (default 0.2; 0 keeps --camera exactly, "
        "principal point included)",
    )
    p.add_argument(
        "--resolutions",
        default=None,
        metavar="WxH,...",
        help="sensor sizes to draw from, one per scene (seeded), e.g. 640x480,848x480,1280x720: real cameras "
        "come in a few sensor modes of several aspect ratios. Each is the --camera lens with its field of "
        "view cropped, centred, to the size's aspect ratio and scaled (K through model/camera.py), jitter "
        "on top; camera.json keeps --camera. Repeat a size to weight it (default: every image at --camera's "
        "size)",
    )
    p.add_argument("--objects-per-image", default=None, help="MIN,MAX annotated objects per image")
    p.add_argument(
        "--model-distractors",
        type=int,
        default=None,
        metavar="MAX",
        help="at most this many unannotated models of --models (those --objects leaves out) standing among "
        "the objects of an image, uniform from 0 (default 3): the objects a detector must learn to pass over",
    )
    p.add_argument(
        "--behind",
        type=float,
        default=None,
        metavar="P",
        help="how often an object on the table is placed just behind another one as the camera sees it, so "
        "that it is partly hidden, as in cluttered real scenes (default 0: every place uniform)",
    )
    p.add_argument(
        "--camera-elevation",
        default=None,
        metavar="LO,HI",
        help="degrees above the table plane the camera looks down from, uniform in [LO, HI] (default "
        "15,75); low views hide objects behind each other more",
    )
    p.add_argument("--backgrounds", default=None, help="folder of background photos (else procedural only)")
    p.add_argument("--preset", default="default", choices=("default", "ci"))
    p.add_argument("--split", default=None, help="split folder name (default: train_synt, as in BOP)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing split folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def config_from_args(args: argparse.Namespace) -> SynthConfig:
    """The SynthConfig of a preset with the command-line overrides applied."""
    from dataclasses import replace

    from training.synthesis.config import CameraConfig, preset
    from training.synthesis.resolution import parse_resolutions

    config = preset(args.preset)
    flags = (
        ("objects", "objects"),
        ("models", "models_dir"),
        ("appearance", "appearance"),
        ("texture_size", "texture_size"),
        ("mesh_units", "mesh_units"),
        ("symmetries", "symmetries_file"),
        ("scenes", "scenes"),
        ("images_per_scene", "images_per_scene"),
        ("seed", "seed"),
        ("workers", "workers"),
        ("split", "split"),
    )
    changes = {attr: getattr(args, flag) for flag, attr in flags if getattr(args, flag) is not None}
    camera = config.camera
    if args.camera:
        parsed = CameraConfig.parse(args.camera)
        camera = replace(
            camera, **{k: getattr(parsed, k) for k in ("fx", "fy", "cx", "cy", "width", "height")}
        )
    if args.resolutions:
        camera = replace(camera, resolutions=parse_resolutions(args.resolutions))
    if args.camera_jitter is not None:
        still = args.camera_jitter == 0.0  # 0 keeps --camera exactly, principal point included
        camera = replace(
            camera,
            focal_jitter=args.camera_jitter,
            aspect_jitter=0.0 if still else camera.aspect_jitter,
            principal_jitter_px=0.0 if still else camera.principal_jitter_px,
        )
    if args.objects_per_image:
        lo, hi = _number_pair(args.objects_per_image, int, "--objects-per-image wants MIN,MAX")
        changes["scene"] = replace(config.scene, min_objects=lo, max_objects=hi)
    if args.model_distractors is not None:
        scene = changes.get("scene", config.scene)
        changes["scene"] = replace(scene, max_model_distractors=args.model_distractors)
    if args.behind is not None:
        changes["scene"] = replace(changes.get("scene", config.scene), behind_probability=args.behind)
    if args.camera_elevation:
        low, high = _number_pair(args.camera_elevation, float, "--camera-elevation wants LO,HI in degrees")
        changes["scene"] = replace(changes.get("scene", config.scene), camera_elevation_deg=(low, high))
    if args.backgrounds:
        changes["background"] = replace(config.background, image_dir=args.backgrounds)
    return replace(config, camera=camera, **changes)


def _number_pair(text: str, kind: type, wants: str) -> tuple:
    """`A,B` as two numbers of `kind`; a ConfigError "WANTS, got 'TEXT'" otherwise."""
    from model.errors import ConfigError

    try:
        first, second = (kind(x) for x in text.split(","))
    except ValueError as err:
        raise ConfigError(f"{wants}, got {text!r}") from err
    return first, second


def run(args: argparse.Namespace) -> int:
    from training.synthesis.generate import generate

    config = config_from_args(args)
    summary = generate(config, args.out, overwrite=args.overwrite, progress=not args.no_progress)
    for note in summary["notes"]:
        print(f"tinypose synth: {note}")
    if summary["resolutions"]:
        sizes = ", ".join(f"{size} x{n}" for size, n in summary["image_sizes"].items())
        print(f"tinypose synth: image sizes (scenes): {sizes}")
    print(
        f"tinypose synth: wrote {summary['images']} images to {args.out}/{summary['split']} "
        f"in {summary['seconds']:.1f} s ({summary['images_per_s']:.1f} img/s after "
        f"{summary['setup_seconds']:.1f} s "
        f"setup, {summary['workers']} worker(s))"
    )
    return 0
