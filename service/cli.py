"""Sub-commands of the service room: serve, predict, openapi.

Arguments are declared with argparse only; FastAPI, uvicorn and onnxruntime are imported inside `run`, and
nothing here ever imports torch.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from model.errors import ConfigError, TinyPoseError


def register(subparsers: argparse._SubParsersAction) -> None:
    serve = subparsers.add_parser("serve", help="serve an exported ONNX engine over HTTP")
    serve.add_argument("--model", type=Path, help="ONNX engine (default: $TINYPOSE_MODEL_PATH)")
    serve.add_argument("--host", help="bind address (default 127.0.0.1, $TINYPOSE_HOST)")
    serve.add_argument("--port", type=int, help="port (default 8000, $TINYPOSE_PORT)")
    serve.add_argument("--providers", help="comma-separated onnxruntime providers, in priority order")
    serve.add_argument("--intra-op-threads", type=int, help="onnxruntime intra-op threads (0 = per core)")
    serve.add_argument(
        "--intra-op-spin",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="idle onnxruntime threads busy-wait (default on; --no-intra-op-spin frees the cores for HTTP)",
    )
    serve.add_argument(
        "--intra-op-spin-between-calls",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="keep onnxruntime's threads spinning after an engine call returns (default off: they stop, "
        "and the HTTP work between calls gets the cores)",
    )
    serve.add_argument("--api-key", help="require this X-API-Key (prefer $TINYPOSE_API_KEY)")
    serve.add_argument("--max-body-bytes", type=int)
    serve.add_argument("--max-pixels", type=int)
    serve.add_argument(
        "--engine-mode",
        choices=("auto", "batch", "parallel"),
        help="batch: micro-batches on every core; parallel: one single-threaded call per core at once; "
        "auto (default): time both at start-up and keep the faster",
    )
    serve.add_argument(
        "--parallel-calls", type=int, help="parallel mode: calls at once (0: intra-op threads, or cores)"
    )
    serve.add_argument("--max-concurrency", type=int, help="batch mode: engine calls at once")
    serve.add_argument("--queue-size", type=int, help="waiting requests before answering 503")
    serve.add_argument("--batch-max-size", type=int, help="batch mode: requests per engine call")
    serve.add_argument("--batch-timeout-ms", type=float, help="micro-batching: wait for a batch to fill")
    serve.add_argument(
        "--fast-jpeg-decode",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="decode large JPEGs at 1/2-1/8 size when the engine input is that much smaller (default on)",
    )
    serve.add_argument(
        "--suppress-duplicates",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="drop detections that repeat a higher-scoring one of their class (default on; a request's "
        "suppress_duplicates overrides it)",
    )
    serve.add_argument("--drain-timeout", type=float, dest="drain_timeout_s",
                       help="on SIGTERM, seconds for the requests inside to finish (default 10)")  # fmt: skip
    serve.add_argument("--demo-page", action=argparse.BooleanOptionalAction, default=None,
                       help="the browser demo page at GET / (default on; off in production)")  # fmt: skip
    serve.add_argument("--log-level", default="info")
    serve.set_defaults(run=run_serve)

    predict = subparsers.add_parser("predict", help="poses for one image, via a server or a local engine")
    predict.add_argument("image", type=Path)
    predict.add_argument("--intrinsics", required=True, help="fx,fy,cx,cy in pixels of the image")
    source = predict.add_mutually_exclusive_group(required=True)
    source.add_argument("--server", help="base URL of a running service, e.g. http://127.0.0.1:8000")
    source.add_argument("--model", type=Path, help="run this ONNX engine in-process instead")
    predict.add_argument("--api-key", help="X-API-Key for --server")
    predict.add_argument("--score-threshold", type=float, help="default: the engine's")
    predict.add_argument("--max-detections", type=int)
    predict.add_argument("--all-labels", action="store_true",
                         help="list an object under every class above the threshold, not once")  # fmt: skip
    predict.add_argument("--keep-duplicates", action="store_true",
                         help="no duplicate suppression (default: a repeat of a higher-scoring detection of "
                              "its class is dropped)")  # fmt: skip
    predict.add_argument("--annotate", type=Path, help="also write the frame with 3D boxes as JPEG")
    predict.set_defaults(run=run_predict)

    openapi = subparsers.add_parser("openapi", help="write the OpenAPI spec generated from the app")
    openapi.add_argument("--output", type=Path, default=Path("openapi.yaml"))
    openapi.set_defaults(run=run_openapi)


def _settings_from_args(args: argparse.Namespace):  # noqa: ANN202 - ServiceSettings, imported lazily
    from service.settings import load_settings

    return load_settings(
        model_path=args.model,
        host=args.host,
        port=args.port,
        providers=args.providers,
        intra_op_threads=args.intra_op_threads,
        intra_op_spin=args.intra_op_spin,
        intra_op_spin_between_calls=args.intra_op_spin_between_calls,
        api_key=args.api_key,
        max_body_bytes=args.max_body_bytes,
        max_pixels=args.max_pixels,
        engine_mode=args.engine_mode,
        parallel_calls=args.parallel_calls,
        max_concurrency=args.max_concurrency,
        queue_size=args.queue_size,
        batch_max_size=args.batch_max_size,
        batch_timeout_ms=args.batch_timeout_ms,
        fast_jpeg_decode=args.fast_jpeg_decode,
        suppress_duplicates=args.suppress_duplicates,
        drain_timeout_s=args.drain_timeout_s,
        demo_page=args.demo_page,
    )


def run_serve(args: argparse.Namespace) -> int:
    """Load the engine first (a bad model fails here in one line), then hand the app to uvicorn."""
    import uvicorn

    from service.app import create_app
    from service.draining import CLOSE_TIMEOUT_S, DrainingServer
    from service.engine import load_engine

    settings = _settings_from_args(args)
    if settings.model_path is None:
        raise ConfigError("--model: no model given (or set TINYPOSE_MODEL_PATH)")
    engine = load_engine(
        settings.model_path, settings.providers, settings.intra_op_threads, settings.intra_op_spin,
        settings.intra_op_spin_between_calls,
    )  # fmt: skip
    print(
        f"tinypose serve: {engine.metadata.model_name} {engine.metadata.model_version} "
        f"on {engine.providers}, http://{settings.host}:{settings.port}",
        file=sys.stderr,
    )
    app = create_app(settings, engine)
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level=args.log_level,
                            timeout_graceful_shutdown=CLOSE_TIMEOUT_S)  # fmt: skip
    # SIGTERM drains first (new work 503, /readyz unready, what is inside answered), then uvicorn closes.
    server = DrainingServer(config, app.state.tinypose.drain, settings.drain_timeout_s)
    with contextlib.suppress(KeyboardInterrupt):  # uvicorn re-raises the Ctrl-C it handled
        server.run()
    return 0


def parse_intrinsics_flag(text: str) -> tuple[float, float, float, float]:
    parts = [part.strip() for part in text.split(",")]
    try:
        values = tuple(float(part) for part in parts)
    except ValueError:
        raise ConfigError(f"--intrinsics: expected fx,fy,cx,cy numbers, got {text!r}") from None
    if len(values) != 4:
        raise ConfigError(f"--intrinsics: expected 4 values fx,fy,cx,cy, got {len(values)}")
    return values  # type: ignore[return-value]


def run_predict(args: argparse.Namespace) -> int:
    """Print the response JSON; with --annotate also write the drawn frame."""
    fx, fy, cx, cy = parse_intrinsics_flag(args.intrinsics)
    if not args.image.is_file():
        raise TinyPoseError(f"{args.image}: image file not found")
    image_bytes = args.image.read_bytes()
    if args.server:
        from service.client import TinyPoseClient

        with TinyPoseClient(args.server, api_key=args.api_key) as client:
            filters = {
                "score_threshold": args.score_threshold,
                "max_detections": args.max_detections,
                "all_labels": args.all_labels,
                "suppress_duplicates": False if args.keep_duplicates else None,
            }
            result = client.predict(image_bytes, (fx, fy, cx, cy), **filters)
            jpeg = client.visualize(image_bytes, (fx, fy, cx, cy), **filters) if args.annotate else None
    else:
        from service.engine import load_engine
        from service.inputs import parse_intrinsics, parse_options
        from service.pipeline import LocalPredictor
        from service.preprocessing import decode_image
        from service.visualize import render_detections

        engine = load_engine(args.model, ["CUDAExecutionProvider", "CPUExecutionProvider"])
        K = parse_intrinsics(fx, fy, cx, cy)
        options = parse_options(
            args.score_threshold, args.max_detections, None, engine.metadata.class_names, args.all_labels,
            False if args.keep_duplicates else None,
        )  # fmt: skip
        result = LocalPredictor(engine).predict(image_bytes, K, options)
        jpeg = (
            render_detections(
                decode_image(image_bytes, 10**9), result.detections, K, engine.metadata.object_boxes
            )
            if args.annotate
            else None
        )
    print(result.model_dump_json(indent=2))
    if jpeg is not None:
        args.annotate.parent.mkdir(parents=True, exist_ok=True)
        args.annotate.write_bytes(jpeg)
        print(f"tinypose predict: wrote {args.annotate}", file=sys.stderr)
    return 0


def openapi_yaml() -> str:
    """The app's OpenAPI spec as deterministic YAML (what `openapi.yaml` must equal): the default
    configuration's, whatever TINYPOSE_* says; a server serves its own at /openapi.json."""
    import yaml

    from service.app import create_app
    from service.settings import ServiceSettings

    spec = create_app(ServiceSettings(model_path=None, api_key=None)).openapi()
    return yaml.safe_dump(spec, sort_keys=True, allow_unicode=True, width=100)


def run_openapi(args: argparse.Namespace) -> int:
    args.output.write_text(openapi_yaml(), encoding="utf-8")
    print(f"tinypose openapi: wrote {args.output}", file=sys.stderr)
    return 0
