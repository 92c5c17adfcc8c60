"""Batch-1 CPU latency of TinyDETR-Pose: eager PyTorch and onnxruntime (the standard, TensorRT-compatible
graph and the fused-attention one), against this CPU's FLOP bound.

The FLOP bound is the model's FLOPs (2 x MAC, `model.flops`) divided by the float32 matmul throughput
measured in the same run with the same thread count; `ratio` = median latency / bound, so 1.0 would mean
the whole network ran at dense-matmul speed. Random weights: latency does not depend on the values.

    python benchmarks/latency.py [--threads 2] [--runs 20] [--sizes 640x640 640x512]

Sizes are HEIGHTxWIDTH of the network input (640x512 = WxH of a letterboxed 640x480 camera: 512 high).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch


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


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--sizes", nargs="+", type=parse_size, default=[(640, 640), (512, 640)])
    args = parser.parse_args()

    import onnxruntime as ort

    from model.export import default_intrinsics, export_onnx
    from model.flops import count_flops
    from model.tinydetr_pose import build_model

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = build_model().eval()
    gemm_before = matmul_flops_per_second()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for height, width in args.sizes:
            flops = count_flops(model, (height, width)).flops
            images = torch.randn(1, 3, height, width)
            intrinsics = default_intrinsics(height, width)[None]
            with torch.no_grad():
                eager = timed(lambda x=images, k=intrinsics: model(x, k), args.runs, args.warmup)
            options = ort.SessionOptions()
            options.intra_op_num_threads = args.threads
            options.inter_op_num_threads = 1
            options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            feed = {"images": images.numpy(), "intrinsics": intrinsics.numpy()}
            sessions = []
            for fused in (False, True):
                name = f"model_{height}x{width}_{'fused' if fused else 'standard'}.onnx"
                path = export_onnx(model, Path(tmp) / name, (height, width), fused_attention=fused)
                sessions.append(ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"]))
            standard, fused = interleaved(
                [lambda s=s, f=feed: s.run(None, f) for s in sessions], args.runs, args.warmup
            )
            rows.append((height, width, flops, eager, standard, fused))
    gemm_after = matmul_flops_per_second()
    gemm = max(gemm_before, gemm_after)

    print(
        f"CPU: {args.threads} threads, float32 matmul {gemm / 1e9:.1f} GFLOP/s "
        f"(1024^3 GEMM, before {gemm_before / 1e9:.1f} / after {gemm_after / 1e9:.1f}; the faster is used)"
    )
    print(
        f"median and min of {args.runs} runs after {args.warmup} warm-ups, batch 1, the two onnxruntime "
        "graphs in interleaved rounds; GFLOPs = 2 x MAC\n"
    )
    print("| input HxW | GFLOPs | FLOP bound ms | path | median ms | min ms | median / bound |")
    print("|---|---:|---:|---|---:|---:|---:|")
    for height, width, flops, eager, standard, fused in rows:
        bound = flops / gemm * 1e3
        paths = (
            ("eager PyTorch", eager),
            ("onnxruntime, standard graph (TensorRT-compatible)", standard),
            ("onnxruntime, fused attention (`--fused-attention`)", fused),
        )
        for name, times in paths:
            median = statistics.median(times) * 1e3
            print(
                f"| {height}x{width} | {flops / 1e9:.2f} | {bound:.1f} | {name} | {median:.1f} | "
                f"{min(times) * 1e3:.1f} | {median / bound:.2f} |"
            )


if __name__ == "__main__":
    main()
