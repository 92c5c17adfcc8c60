"""The evaluation report: the paper's per-object table (terminal, markdown, CSV), accuracy-threshold curves
and images with predicted (red) and ground-truth (green) 3D boxes."""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from model.drawing import draw_box_and_axes
from training.metrics.auc import accuracy_curve

PRED_RGB = (255, 0, 0)
GT_RGB = (0, 255, 0)


def table_rows(result: Any, names: Mapping[int, str]) -> list[tuple[str, float, float]]:
    """(object name, AUC ADD-S, AUC ADD(-S)) per object, then the mean over objects and the pooled value."""
    rows = [
        (names.get(obj, str(obj)), result.auc_adds.per_object[obj], result.auc_add_s.per_object[obj])
        for obj in sorted(result.auc_adds.per_object)
    ]
    rows.append(("MEAN (over objects)", result.auc_adds.mean, result.auc_add_s.mean))
    rows.append(("ALL (pooled instances)", result.auc_adds.pooled, result.auc_add_s.pooled))
    return rows


def _bop_lines(result: Any) -> list[str]:
    if result.bop is None:
        return []

    def fmt(value: float | None) -> str:
        return "n/a" if value is None else f"{value:.4f}"

    bop = result.bop
    return [f"BOP19: AR {fmt(bop.ar)}  AR_VSD {fmt(bop.ar_vsd)}  AR_MSSD {fmt(bop.ar_mssd)}  "
            f"AR_MSPD {fmt(bop.ar_mspd)}  ({bop.target_count} targets)"]  # fmt: skip


def terminal_table(result: Any, names: Mapping[int, str]) -> str:
    rows = table_rows(result, names)
    width = max(len(r[0]) for r in rows)
    lines = [f"{'object':<{width}}  {'AUC ADD-S':>9}  {'AUC ADD(-S)':>11}", "-" * (width + 24)]
    for index, (name, adds, add_s) in enumerate(rows):
        if index == len(rows) - 2:
            lines.append("-" * (width + 24))
        lines.append(f"{name:<{width}}  {adds:9.2f}  {add_s:11.2f}")
    return "\n".join(lines + _bop_lines(result))


def markdown_table(result: Any, names: Mapping[int, str]) -> str:
    lines = ["| object | AUC ADD-S | AUC ADD(-S) |", "| --- | ---: | ---: |"]
    lines += [f"| {name} | {adds:.2f} | {add_s:.2f} |" for name, adds, add_s in table_rows(result, names)]
    return "\n".join(lines + [""] + _bop_lines(result)) + "\n"


def write_csv_table(path: Path, result: Any, names: Mapping[int, str]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["object", "auc_adds", "auc_add_s"])
        for name, adds, add_s in table_rows(result, names):
            writer.writerow([name, f"{adds:.4f}", f"{add_s:.4f}"])


def plot_curves(path: Path, result: Any, names: Mapping[int, str]) -> None:
    """Accuracy vs threshold (0 to 0.1 m) for ADD-S and ADD(-S): every object plus all instances pooled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(12, 5), sharey=True)
    for axis, key, label in ((axes[0], "adds_m", "ADD-S"), (axes[1], "add_or_adds_m", "ADD(-S)")):
        for obj in sorted({i.obj_id for i in result.instances}):
            thresholds, accuracy = accuracy_curve(
                [getattr(i, key) for i in result.instances if i.obj_id == obj]
            )
            axis.plot(thresholds * 100, accuracy, linewidth=0.8, label=names.get(obj, str(obj)))
        thresholds, accuracy = accuracy_curve([getattr(i, key) for i in result.instances])
        axis.plot(thresholds * 100, accuracy, color="black", linewidth=2.0, label="all")
        axis.set(xlabel=f"{label} threshold (cm)", title=label, xlim=(0, 10), ylim=(0, 1))
        axis.grid(alpha=0.3)
    axes[0].set_ylabel("accuracy")
    axes[1].legend(fontsize=6, ncol=2, loc="lower right")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def draw_images(folder: Path, result: Any, data: Any, max_images: int) -> list[Path]:
    """Up to `max_images` images with GT (green) and assigned predicted (red) boxes."""
    import cv2

    from training.data import read_rgb

    folder.mkdir(parents=True, exist_ok=True)
    by_image: dict[tuple[int, int], list] = {}
    for inst in result.instances:
        by_image.setdefault((inst.scene_id, inst.im_id), []).append(inst)
    records = {(r.scene_id, r.im_id): r for r in data.records}
    written = []
    for key in sorted(by_image)[: max(0, max_images)]:
        record = records[key]
        image = read_rgb(record.rgb_path)
        gts = {g.gt_id: g for g in record.instances}
        for inst in by_image[key]:
            corners = data.models[inst.obj_id].bbox_corners_m()
            gt = gts[inst.gt_id]
            draw_box_and_axes(image, gt.R, gt.t_m, record.K, corners, GT_RGB, thickness=2)
            if inst.prediction is not None:
                pred = inst.prediction
                draw_box_and_axes(image, pred.R, pred.t_m, record.K, corners, PRED_RGB, thickness=2)
        path = folder / f"{key[0]:06d}_{key[1]:06d}.png"
        cv2.imwrite(str(path), image[:, :, ::-1])
        written.append(path)
    return written


def write_report(
    folder: str | Path, result: Any, data: Any, names: Mapping[int, str], max_images: int = 8
) -> Path:
    """Write table.md, table.csv, metrics.json, curves.png and images/ into `folder`."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "table.md").write_text(markdown_table(result, names), encoding="utf-8")
    write_csv_table(folder / "table.csv", result, names)
    (folder / "metrics.json").write_text(json.dumps(result.to_json_dict(), indent=2) + "\n")
    plot_curves(folder / "curves.png", result, names)
    draw_images(folder / "images", result, data, max_images)
    return folder
