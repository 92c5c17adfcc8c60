"""CPU latency and throughput of TinyDETR-Pose: eager PyTorch and three onnxruntime engines (the standard,
TensorRT-compatible graph, the fused-attention graph, and its static INT8 version), against this CPU's
FLOP bound, with onnxruntime's profile summed by part of the network.

The FLOP bound is the model's FLOPs (2 x MAC, `model.flops`) divided by the float32 matmul throughput
measured in the same run with the same thread count; `ratio` = median latency / bound, so 1.0 would mean
the whole network ran at dense float32 matmul speed (an INT8 engine can beat it). All four paths are timed
in the same interleaved rounds, at batch 1 (latency) and at `--batch` (throughput, images/s). Random
weights: latency does not depend on the values; the INT8 engine is calibrated on a few random frames for
the same reason (`tinypose export --quantize int8 --calibration DATA` calibrates on real ones).

    python benchmarks/latency.py [--threads 2] [--runs 8] [--batch 4] [--sizes 640x640 512x640]

Sizes are HEIGHTxWIDTH of the network input (512x640 = a letterboxed 640x480 camera: 512 high).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PATHS: tuple[str, ...] = ("eager", "standard", "fused", "int8")
PATH_NAMES = {
    "eager": "eager PyTorch",
    "standard": "onnxruntime, standard graph (`--target tensorrt`)",
    "fused": "onnxruntime, fused attention (`--target onnxruntime`, the default)",
    "int8": "onnxruntime, INT8 of the fused graph (`--quantize int8`)",
}


def timed(fn: Callable[[], object], runs: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times


def interleaved(
    fns: list[Callable[[], object]], runs: int, warmup: int, rounds: int = 4
) -> list[list[float]]:
    """Times of each function, measured in `rounds` alternating slices (A B B A ...), so that the machine's
    drift between minutes falls on all of them alike."""
    for fn in fns:
        for _ in range(warmup):
            fn()
    times: list[list[float]] = [[] for _ in fns]
    per_round = max(1, runs // rounds)
    for r in range(rounds):
        order = range(len(fns)) if r % 2 == 0 else reversed(range(len(fns)))
        for i in order:
            times[i] += timed(fns[i], per_round, warmup=0)
    return times


def matmul_flops_per_second(size: int = 1024, runs: int = 20) -> float:
    """Dense float32 GEMM throughput (the baseline every network number is divided by)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    times = timed(lambda: a @ b, runs, warmup=5)
    return 2.0 * size**3 / statistics.median(times)


def parse_size(text: str) -> tuple[int, int]:
    height, width = (int(v) for v in text.lower().split("x"))
    return height, width


def session_options(threads: int):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return options


def random_feeds(count: int, height: int, width: int, seed: int = 0):
    """Batch-1 feeds of normalised-looking random frames with a plausible K."""
    from model.export import default_intrinsics

    generator = np.random.default_rng(seed)
    intrinsics = default_intrinsics(height, width)[None].numpy()
    for _ in range(count):
        images = generator.standard_normal((1, 3, height, width)).astype(np.float32)
        yield {"images": images, "intrinsics": intrinsics}


def profile_by_part(path: Path, feed: dict, threads: int, runs: int, workdir: Path) -> dict[str, float]:
    """Milliseconds per run spent in each part of the network (`model.quantize.graph_part`), from an
    onnxruntime profile of `runs` runs; nodes onnxruntime created are placed by their tensors' names."""
    import onnx
    import onnxruntime as ort

    from model.quantize import graph_part

    options = session_options(threads)
    options.enable_profiling = True
    options.profile_file_prefix = str(workdir / f"profile_{path.stem}")
    optimized = workdir / f"optimized_{path.stem}.onnx"
    options.optimized_model_filepath = str(optimized)
    options.log_severity_level = 3
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    session.run(None, feed)  # warm-up, left out below
    for _ in range(runs):
        session.run(None, feed)
    trace = json.loads(Path(session.end_profiling()).read_text())
    graph = onnx.load(str(optimized), load_external_data=False).graph
    part_of = {node.name: graph_part(node.name, *node.output, *node.input) for node in graph.node}
    totals: dict[str, float] = defaultdict(float)
    runs_seen = 0
    for event in trace:
        if event.get("cat") == "Session" and event.get("name") == "model_run":
            runs_seen += 1
        if event.get("cat") != "Node" or not event.get("name", "").endswith("_kernel_time"):
            continue
        name = event["name"][: -len("_kernel_time")]
        totals[part_of.get(name, graph_part(name))] += event["dur"] / 1e3
    # The warm-up run is in the trace too: average over every run it holds.
    return {part: total / max(runs_seen, 1) for part, total in totals.items()}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=8, help="timed runs per path and batch size")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--batch", type=int, default=4, help="batch size of the throughput figures")
    parser.add_argument("--calibration-frames", type=int, default=4, help="random frames the INT8 engine "
                        "is calibrated on")  # fmt: skip
    parser.add_argument("--profile-runs", type=int, default=3, help="profiled batch-1 runs per engine "
                        "(0: no profile)")  # fmt: skip
    parser.add_argument("--sizes", nargs="+", type=parse_size, default=[(640, 640), (512, 640)])
    args = parser.parse_args()

    import onnxruntime as ort

    from model.export import default_intrinsics, export_onnx
    from model.flops import count_flops
    from model.quantize import PARTS, quantize_engine
    from model.tinydetr_pose import build_model

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = build_model().eval()
    gemm_before = matmul_flops_per_second()
    rows, profiles = [], []
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        for height, width in args.sizes:
            flops = count_flops(model, (height, width)).flops
            engines = {}
            for name, fused in (("standard", False), ("fused", True)):
                engines[name] = export_onnx(
                    model,
                    workdir / f"model_{height}x{width}_{name}.onnx",
                    (height, width),
                    target="onnxruntime" if fused else "tensorrt",
                )
            engines["int8"] = quantize_engine(
                engines["fused"],
                workdir / f"model_{height}x{width}_int8.onnx",
                random_feeds(args.calibration_frames, height, width),
            )
            sessions = {
                name: ort.InferenceSession(
                    str(path), session_options(args.threads), providers=["CPUExecutionProvider"]
                )  # fmt: skip
                for name, path in engines.items()
            }
            times = {}
            for batch in sorted({1, args.batch}):
                images = torch.randn(batch, 3, height, width)
                intrinsics = default_intrinsics(height, width)[None].repeat(batch, 1, 1)
                feed = {"images": images.numpy(), "intrinsics": intrinsics.numpy()}

                def eager(x=images, k=intrinsics):
                    with torch.no_grad():
                        return model(x, k)

                fns = [eager] + [lambda s=sessions[n], f=feed: s.run(None, f) for n in PATHS[1:]]
                for name, path_times in zip(PATHS, interleaved(fns, args.runs, args.warmup), strict=True):
                    times[name, batch] = path_times
            rows.append((height, width, flops, times))
            if args.profile_runs > 0:
                feed = next(random_feeds(1, height, width, seed=1))
                profiles.append((height, width, {
                    name: profile_by_part(path, feed, args.threads, args.profile_runs, workdir)
                    for name, path in engines.items()
                }))  # fmt: skip
    gemm_after = matmul_flops_per_second()
    gemm = max(gemm_before, gemm_after)

    print(
        f"CPU: {args.threads} threads, float32 matmul {gemm / 1e9:.1f} GFLOP/s "
        f"(1024^3 GEMM, before {gemm_before / 1e9:.1f} / after {gemm_after / 1e9:.1f}; the faster is used)"
    )
    print(
        f"median and min of {args.runs} runs after {args.warmup} warm-ups, the four paths in interleaved "
        f"rounds; batch 1 latency and batch {args.batch} throughput; GFLOPs = 2 x MAC\n"
    )
    print(f"| input HxW | GFLOPs | FLOP bound ms | path | median ms | min ms | median / bound | "
          f"batch {args.batch} images/s | vs fused fp32 |")  # fmt: skip
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|")
    for height, width, flops, times in rows:
        bound = flops / gemm * 1e3
        fused_median = statistics.median(times["fused", 1])
        for name in PATHS:
            median = statistics.median(times[name, 1])
            throughput = args.batch / statistics.median(times[name, args.batch])
            print(
                f"| {height}x{width} | {flops / 1e9:.2f} | {bound:.1f} | {PATH_NAMES[name]} | "
                f"{median * 1e3:.1f} | {min(times[name, 1]) * 1e3:.1f} | {median * 1e3 / bound:.2f} | "
                f"{throughput:.2f} | {fused_median / median:.2f}x |"
            )
    for height, width, by_engine in profiles:
        print(f"\nonnxruntime profile at {height}x{width}, batch 1: kernel ms per run by part "
              f"(mean of {args.profile_runs} profiled runs and the warm-up)\n")  # fmt: skip
        names = list(by_engine)
        print("| part | " + " | ".join(names) + " |")
        print("|---|" + "---:|" * len(names))
        for part in (*PARTS, *sorted({p for parts in by_engine.values() for p in parts} - set(PARTS))):
            if any(part in by_engine[n] for n in names):
                cells = " | ".join(f"{by_engine[n].get(part, 0.0):.1f}" for n in names)
                print(f"| {part} | {cells} |")
        totals = " | ".join(f"{sum(by_engine[n].values()):.1f}" for n in names)
        print(f"| total | {totals} |")


if __name__ == "__main__":
    main()
