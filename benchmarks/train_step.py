"""One training step (forward + loss + backward + AdamW step) at batch 2, 640x640, 13 groups, on the CPU.

The first baseline measured in the same run is the forward pass alone in training mode, so the printed ratio
says what the matcher, the losses, the backward pass and the optimiser add on top. Run:
`python benchmarks/train_step.py`; `--profile` prints where one step's time goes by part of the network
(ViT attention and MLP, projector, two-stage selection, decoder, grid_sample, heads, matcher, losses,
optimiser; forward and backward apart, `benchmarks/step_profile.py`), `--profile-ops` each part by op.

The second baseline is the step's FLOP floor: the forward FLOPs of model + losses (2 x MAC over matmul, conv
and attention, `torch.utils.flop_counter`) times 3 (the backward pass computes two products per forward
product: gradients of the inputs and of the weights), divided by the float32 GEMM rate measured in the same
run. No implementation of the same float32 computation can step faster than that floor on this CPU. At 640,
batch 2, 13 groups the decoder's 2 x 1300 queries cost about as much as the ViT.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as `python benchmarks/train_step.py`

from benchmarks.latency import matmul_flops_per_second  # noqa: E402
from model.config import ModelConfig  # noqa: E402
from model.tinydetr_pose import build_model  # noqa: E402
from training.config import OptimConfig  # noqa: E402
from training.losses import LossConfig, SetCriterion  # noqa: E402
from training.matcher import HungarianMatcher  # noqa: E402
from training.optim import build_optimizer  # noqa: E402


def synthetic_batch(batch: int, size: int, objects: int, num_classes: int, points: int):
    g = torch.Generator().manual_seed(0)
    images = torch.randn(batch, 3, size, size, generator=g)
    K = torch.tensor([[600.0, 0, size / 2], [0, 600.0, size / 2], [0, 0, 1]]).expand(batch, 3, 3).clone()
    targets = []
    for _ in range(batch):
        centres = torch.rand(objects, 2, generator=g) * 0.6 + 0.2
        targets.append(
            {
                "labels": torch.randint(0, num_classes, (objects,), generator=g),
                "boxes": torch.cat([centres, torch.rand(objects, 2, generator=g) * 0.2 + 0.1], 1),
                "centers": centres,
                "rotations": torch.eye(3).expand(objects, 3, 3).clone(),
                "translations": torch.cat([torch.zeros(objects, 2), torch.full((objects, 1), 0.8)], 1),
                "log_depth": torch.full((objects,), 0.0),
                "points": (torch.rand(objects, points, 3, generator=g) - 0.5) * 0.1,
            }
        )
    return images, K, targets


def forward_loss_flops(model, criterion, images, K, targets, size: int) -> float:  # noqa: ANN001
    """FLOPs (2 x MAC) of one forward pass plus the losses, counted by torch's FlopCounterMode, with the
    global attention's CPU flash kernel counted too (torch's registry lacks it)."""
    from torch.utils.flop_counter import FlopCounterMode

    from model.flops import cpu_attention_flop_mapping

    counter = FlopCounterMode(display=False, custom_mapping=cpu_attention_flop_mapping())
    with counter:  # with autograd on, as in training
        criterion(model(images, K), targets, (size, size))
    return float(counter.get_total_flops())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=640)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--groups", type=int, default=13)
    parser.add_argument("--objects", type=int, default=4, help="ground-truth objects per image")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--profile", action="store_true", help="print where one step's time goes, by part")
    parser.add_argument("--profile-ops", action="store_true", help="--profile, each part split by op")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = ModelConfig(input_height=args.size, input_width=args.size, group_detr=args.groups)
    model = build_model(config).train()
    optimizer = build_optimizer(model, OptimConfig(), config.encoder.depth)
    criterion = SetCriterion(LossConfig(), HungarianMatcher(), config.num_queries)
    images, K, targets = synthetic_batch(args.batch, args.size, args.objects, config.num_classes, 512)

    def forward_only() -> None:
        with torch.no_grad():
            model(images, K)

    def train_step() -> None:
        outputs = model(images, K)
        loss = criterion(outputs, targets, (args.size, args.size)).total
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 0.1)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    def timed(fn) -> list[float]:
        fn()  # warm-up
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        return times

    if args.profile or args.profile_ops:
        from benchmarks.step_profile import print_table, profile_by_part

        hw = (args.size, args.size)
        table = profile_by_part(model, criterion, optimizer, images, K, targets, hw, args.profile_ops)
        print_table(table, 40 if args.profile_ops else None)
        return
    base = timed(forward_only)
    step = timed(train_step)
    gemm = max(matmul_flops_per_second(), matmul_flops_per_second())
    step_flops = 3.0 * forward_loss_flops(model, criterion, images, K, targets, args.size)
    floor = step_flops / gemm
    median_base, median_step = statistics.median(base), statistics.median(step)
    print(f"input {args.batch}x3x{args.size}x{args.size}, {args.groups} groups, {args.objects} objects/img, "
          f"{args.threads} threads, {args.repeats} runs (median / min)")  # fmt: skip
    print(f"forward only (no grad, train mode): {median_base:.3f} s / {min(base):.3f} s")
    print(f"training step:                      {median_step:.3f} s / {min(step):.3f} s "
          f"= {args.batch / median_step:.2f} images/s")  # fmt: skip
    print(f"ratio step / forward: {median_step / median_base:.2f}x; target <= 2.0 s, reference 4.3 s "
          f"({4.3 / median_step:.2f}x faster than the reference)")  # fmt: skip
    print(f"FLOP floor: {step_flops / 1e9:.0f} GFLOP per step (3 x forward) at {gemm / 1e9:.1f} GFLOP/s "
          f"= {floor:.2f} s; step / floor = {median_step / floor:.2f}x")  # fmt: skip


if __name__ == "__main__":
    main()
