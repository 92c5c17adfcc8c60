"""The training loop: config overrides, parameter groups and schedule, multi-scale resize, a real run on a
tiny BOP fixture, kill-and-resume, 2-process gloo DDP and the overfit test (ADD-S AUC > 80)."""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

from model.checkpoint import save_checkpoint
from model.config import PoseHeadConfig, tiny
from model.errors import CheckpointError, ConfigError
from model.tinydetr_pose import build_model
from tests.bop_fixtures import make_bop_dataset
from training.augment import AugmentConfig, GeometricConfig
from training.config import OptimConfig, load_config, resumed_config
from training.init_weights import initialise_weights
from training.optim import build_optimizer, lr_factor, parameter_groups
from training.train_data import resize_batch

REPO = Path(__file__).resolve().parents[1]
CI_CONFIG = REPO / "configs" / "ci.yaml"
ENTRY = textwrap.dedent(
    """
    import argparse, sys
    from training import train_command
    parser = argparse.ArgumentParser()
    train_command.register(parser.add_subparsers())
    args = parser.parse_args(["train"] + sys.argv[1:])
    sys.exit(args.run(args))
    """
)
# The same entry, killed by SIGKILL the moment last.pt of a given step is on disk: a crash at a known point
# rather than a race between a polling test and a run that may finish first on a fast machine.
KILLED_ENTRY = textwrap.dedent(
    """
    import os, signal
    from pathlib import Path
    from training import loop
    KILL_AFTER_STEP = int(os.environ["KILL_AFTER_STEP"])
    saved = loop.atomic_save
    def save_then_die(data, path):
        saved(data, path)
        if Path(path).name == "last.pt" and data["train_state"]["step"] >= KILL_AFTER_STEP:
            os.kill(os.getpid(), signal.SIGKILL)
    loop.atomic_save = save_then_die
    """
)


@pytest.fixture(scope="module")
def fixture_data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bop") / "data"
    make_bop_dataset(root, split="train", images_per_scene=4, image_hw=(120, 160), separated=True)
    return root


def _entry(tmp_path: Path) -> Path:
    script = tmp_path / "train_entry.py"
    script.write_text(ENTRY)
    return script


def _rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "results.csv").open() as handle:
        return list(csv.DictReader(handle))


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


def test_config_overrides_and_unknown_keys(tmp_path):
    config = load_config(CI_CONFIG, ["optim.lr=2e-4", "model.group_detr=3", "sizes=[64,128]", "data.root=x"])
    assert config.optim.lr == 2e-4 and config.model.group_detr == 3 and config.sizes == (64, 128)
    assert config.model.encoder.depth == 2 and config.model.num_classes == 3
    assert load_config(None).model == load_config(None, ["model.preset=tiny"]).model
    for bad in (["optim.lrr=1"], ["model.encoder.dept=2"], ["sizes=[100]"], ["epochs=many"], ["nokey"]):
        with pytest.raises(ConfigError):
            load_config(CI_CONFIG, bad)
    (tmp_path / "bad.yaml").write_text("optim: {lr: 1e-4, typo: 3}\n")
    with pytest.raises(ConfigError, match="optim.typo"):
        load_config(tmp_path / "bad.yaml")
    resolved = tmp_path / "resolved.yaml"
    resolved.write_text(config.to_yaml())
    assert load_config(resolved) == config


def test_augmentation_is_configurable_from_the_yaml(tmp_path):
    assert load_config(CI_CONFIG).data.augment == AugmentConfig(enabled=False)  # `augment: false`
    assert load_config(None, ["data.augment=true"]).data.augment == AugmentConfig()
    (tmp_path / "augment.yaml").write_text(
        "data:\n  augment:\n    photometric: {p_jpeg: 0.0, blur_sigma: [0.5, 1.0]}\n"
        "    geometric: {scale: [0.9, 1.1]}\n"
    )
    config = load_config(tmp_path / "augment.yaml", ["data.augment.geometric.p=0.5"])
    augment = config.data.augment
    assert augment.enabled and augment.photometric.p_jpeg == 0.0
    assert augment.photometric.blur_sigma == (0.5, 1.0)
    assert augment.geometric == GeometricConfig(p=0.5, scale=(0.9, 1.1))
    # a field of a section given as true/false, and the resolved config reads back the same
    assert load_config(CI_CONFIG, ["data.augment.geometric.p=0.5"]).data.augment.geometric.p == 0.5
    (tmp_path / "resolved.yaml").write_text(config.to_yaml())
    assert load_config(tmp_path / "resolved.yaml") == config
    with pytest.raises(ConfigError, match="data.augment.photometric.p_colour"):
        load_config(None, ["data.augment.photometric.p_colour=1"])
    # a run saved with `augment: true` resumes unchanged
    saved = load_config(None).to_dict()
    saved["data"]["augment"] = True
    assert resumed_config(saved, ["epochs=3"])[1] == ["epochs"]


def test_parameter_groups_follow_lwdetr():
    from model.tinydetr_pose import build_model

    config = load_config(CI_CONFIG).model
    model = build_model(config)
    optim = OptimConfig()
    groups = parameter_groups(model, optim, config.encoder.depth)
    by_name = {name: group for group in groups for name in group["names"]}
    depth = config.encoder.depth
    block = next(
        n for n in by_name if n.startswith("backbone.0.encoder.blocks.1.") and n.endswith("fc1.weight")
    )
    assert math.isclose(by_name[block]["lr"], 1.5e-4 * 0.8 ** (depth - 1) * 0.49)
    pos = next(n for n in by_name if "pos_embed" in n)
    assert by_name[pos]["weight_decay"] == 0 and math.isclose(
        by_name[pos]["lr"], 1.5e-4 * 0.8 ** (depth + 1) * 0.49
    )
    norm_bias = next(n for n in by_name if n.startswith("backbone.0.encoder.") and n.endswith("norm1.bias"))
    assert by_name[norm_bias]["weight_decay"] == 0
    decoder = next(n for n in by_name if n.startswith("transformer.decoder."))
    assert math.isclose(by_name[decoder]["lr"], 0.7e-4) and by_name[decoder]["weight_decay"] == 1e-4
    assert by_name["class_embed.weight"]["lr"] == 1e-4
    assert len(by_name) == sum(1 for p in model.parameters() if p.requires_grad)
    build_optimizer(model, optim, depth)  # every parameter exactly once, or AdamW raises


def test_schedules():
    constant = OptimConfig()
    assert [lr_factor(s, 100, constant) for s in (0, 50, 99)] == [1.0, 1.0, 1.0]
    cosine = OptimConfig(schedule="cosine", warmup_steps=10, min_lr_ratio=0.1)
    assert math.isclose(lr_factor(0, 110, cosine), 0.1) and math.isclose(lr_factor(9, 110, cosine), 1.0)
    assert math.isclose(lr_factor(10, 110, cosine), 1.0)
    assert math.isclose(lr_factor(60, 110, cosine), 0.55)
    assert math.isclose(lr_factor(110, 110, cosine), 0.1)
    dropped = OptimConfig(warmup_steps=10, lr_drop_step=50, lr_drop_factor=0.2)
    assert [lr_factor(s, 100, dropped) for s in (4, 49, 50, 99)] == [0.5, 1.0, 0.2, 0.2]
    with pytest.raises(ConfigError, match="lr_drop"):
        load_config(None, ["optim.lr_drop_factor=0"])


def test_overrides_may_stand_before_and_after_options(capsys):
    import tinypose

    args = tinypose.parse(["train", "--config", "c.yaml", "a=1", "--name", "n", "b.c=2", "--resume", "d=x"])
    assert args.overrides == ["a=1", "b.c=2", "d=x"] and args.name == "n" and args.resume
    with pytest.raises(SystemExit) as exit_info:
        tinypose.parse(["train", "a=1", "--name", "n", "stray"])
    assert exit_info.value.code == 2 and "unrecognized arguments: stray" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        tinypose.parse(["info", "a=1"])  # a command without overrides keeps argparse's check


def test_resume_may_change_the_rate_and_length_but_not_the_run():
    saved = load_config(None, ["epochs=4", "optim.lr=2e-4", "data.root=data/x"]).to_dict()
    same, changed = resumed_config(saved, ["epochs=4", "data.root=data/x", "name=run"])
    assert changed == [] and same.to_dict() == saved
    longer, changed = resumed_config(saved, ["epochs=6", "optim.lr_drop_step=300", "ema.decay=0.999"])
    assert changed == ["ema.decay", "epochs", "optim.lr_drop_step"]
    assert (longer.epochs, longer.optim.lr_drop_step, longer.optim.lr) == (6, 300, 2e-4)
    for override in ("optim.lr=1e-3", "model.input_height=320", "batch_size=8"):
        with pytest.raises(ConfigError, match=f"cannot change {override.split('=')[0]} "):
            resumed_config(saved, [override])
    with pytest.raises(ConfigError, match="optim.typo"):
        resumed_config(saved, ["optim.typo=1"])


def test_fine_tuning_across_depth_parametrisations_restarts_the_depth_output_only(tmp_path):
    torch.manual_seed(0)
    direct = build_model(tiny(group_detr=1))
    with torch.no_grad():
        for parameter in direct.parameters():
            parameter.add_(0.01)  # distinguishable from a fresh initialisation
    path = save_checkpoint(tmp_path / "direct.pt", direct, direct.config)
    fresh = build_model(tiny(group_detr=1, pose=PoseHeadConfig(depth_from_box=True)))
    fresh_state = {k: v.clone() for k, v in fresh.state_dict().items()}
    config = load_config(
        None, ["init.kind=checkpoint", f"init.path={path}", "model.pose.depth_from_box=true"]
    )
    report = initialise_weights(fresh, config)
    assert (
        "kept fresh: pose_heads.depth_embed.layers.1.bias, pose_heads.depth_embed.layers.1.weight" in report
    )
    loaded, source = fresh.state_dict(), direct.state_dict()
    for key in loaded:
        expected = fresh_state[key] if key.startswith("pose_heads.depth_embed.layers.1.") else source[key]
        assert torch.equal(loaded[key], expected), key
    # the same parametrisation loads everything
    same = build_model(tiny(group_detr=1))
    assert "kept fresh" not in initialise_weights(
        same, load_config(None, ["init.kind=checkpoint", f"init.path={path}"])
    )
    assert torch.equal(
        same.state_dict()["pose_heads.depth_embed.layers.1.bias"],
        source["pose_heads.depth_embed.layers.1.bias"],
    )


def test_fine_tuning_across_query_group_counts_keeps_the_trained_group(tmp_path):
    """An inference checkpoint (1 group) into a 3-group run, and a 3-group training one into 1 group."""
    torch.manual_seed(0)
    inference = build_model(tiny(group_detr=1))
    with torch.no_grad():
        for parameter in inference.parameters():
            parameter.add_(0.01)
    path = save_checkpoint(tmp_path / "inference.pt", inference, inference.config)
    grouped = build_model(tiny(group_detr=3))
    fresh_state = {k: v.clone() for k, v in grouped.state_dict().items()}
    config = load_config(None, ["init.kind=checkpoint", f"init.path={path}", "model.group_detr=3"])
    report = initialise_weights(grouped, config)
    assert "query groups 1-2 start fresh: the checkpoint has 1" in report
    rows = inference.config.num_queries
    for key in ("query_feat.weight", "refpoint_embed.weight"):
        loaded = grouped.state_dict()[key]
        assert torch.equal(loaded[:rows], inference.state_dict()[key]), key
        assert torch.equal(loaded[rows:], fresh_state[key][rows:]), key
    assert torch.equal(
        grouped.state_dict()["transformer.enc_output.0.weight"],
        inference.state_dict()["transformer.enc_output.0.weight"],
    )
    path = save_checkpoint(tmp_path / "grouped.pt", grouped, grouped.config)
    single = build_model(tiny(group_detr=1))
    report = initialise_weights(single, load_config(None, ["init.kind=checkpoint", f"init.path={path}"]))
    assert "start fresh" not in report
    assert report.endswith(f"loaded {len(single.state_dict())} of {len(single.state_dict())} tensors")
    assert torch.equal(
        single.state_dict()["query_feat.weight"], grouped.state_dict()["query_feat.weight"][:rows]
    )


def test_ema_weights_load_from_a_training_checkpoint(tmp_path):
    """`load_model(last.pt, ema=True)` (eval and export `--ema`) takes the averaged weights, not the raw."""
    from model.checkpoint import checkpoint_dict, load_model
    from training.ema import ModelEMA

    config = tiny().replace(num_classes=2, class_names=("a", "b"))
    torch.manual_seed(0)
    model = build_model(config)
    ema = ModelEMA(model, decay=0.5)
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.add_(1.0)
    ema.update(model)  # the average sits halfway between the initial and the shifted weights
    last = tmp_path / "last.pt"
    torch.save({**checkpoint_dict(model, config), "ema": ema.state_dict(), "train_state": {"step": 42}}, last)

    raw, _ = load_model(last)
    averaged, checkpoint = load_model(last, ema=True)
    name, value = next(iter(model.state_dict().items()))
    assert torch.equal(raw.state_dict()[name], value)
    assert torch.equal(averaged.state_dict()[name], ema.module.state_dict()[name])
    assert not torch.equal(averaged.state_dict()[name], value)
    assert checkpoint.metadata["weights"] == "ema" and checkpoint.metadata["step"] == 42

    plain = save_checkpoint(tmp_path / "plain.pt", model, config)
    with pytest.raises(CheckpointError, match="no EMA weights"):
        load_model(plain, ema=True)


def test_resize_batch_keeps_the_targets_consistent():
    images = torch.rand(1, 3, 128, 192)
    K = torch.tensor([[[200.0, 0, 96], [0, 210.0, 64], [0, 0, 1]]])
    target = {"boxes": torch.rand(1, 4), "log_depth": torch.tensor([0.3])}
    out_images, out_K, (out_target,) = resize_batch(images, K, [target], 64)
    assert out_images.shape == (1, 3, 64, 64)
    sx, sy = 64 / 192, 64 / 128
    assert torch.allclose(out_K[0, 0], torch.tensor([200 * sx, 0, 96 * sx]))
    assert torch.allclose(out_K[0, 1], torch.tensor([0, 210 * sy, 64 * sy]))
    # log canonical depth = log(t_z f_c / sqrt(fx fy)) shifts by -log sqrt(sx sy).
    assert torch.isclose(out_target["log_depth"], torch.tensor([0.3 - 0.5 * math.log(sx * sy)])).all()
    assert torch.equal(out_target["boxes"], target["boxes"])


def test_time_limit_stops_with_a_checkpoint_that_resume_continues(fixture_data, tmp_path, capsys):
    from training.loop import train

    overrides = [
        f"data.root={fixture_data}", f"runs_dir={tmp_path}", "epochs=2", "batch_size=1",
        "max_steps_per_epoch=3", "data.val_split=", "name=budget", "time_limit_s=1e-9",
    ]  # fmt: skip
    run_dir = train(load_config(CI_CONFIG, overrides))
    stopped = torch.load(run_dir / "last.pt", weights_only=True)["train_state"]
    # The limit is checked after each optimiser step: one step, still inside the first epoch.
    assert (stopped["step"], stopped["epoch"], stopped["batches_in_epoch"]) == (1, 0, 1)
    assert not (run_dir / "results.csv").exists()
    assert "stopped after step 1 of 6 (time_limit_s=1e-09)" in capsys.readouterr().out
    train(load_config(CI_CONFIG, overrides), resume=True, resume_overrides=("time_limit_s=0",))
    final = torch.load(run_dir / "last.pt", weights_only=True)["train_state"]
    assert (final["step"], final["epoch"]) == (6, 2)
    assert [int(r["step"]) for r in _rows(run_dir)] == [3, 6]
    with pytest.raises(ConfigError, match="time_limit_s"):
        load_config(CI_CONFIG, ["time_limit_s=-1"])


def test_an_epoch_split_by_a_stop_is_logged_over_all_its_steps(fixture_data, tmp_path):
    """A stop on an epoch's last step and its resume log the same epoch rows as a run never stopped: the
    epoch's running totals travel in last.pt, so the row after the resume is not that of the empty rest."""
    from training.loop import train

    def overrides(name: str, limit: str) -> list[str]:
        return [
            f"data.root={fixture_data}", f"runs_dir={tmp_path}", "epochs=2", "batch_size=1",
            "max_steps_per_epoch=1", "data.val_split=", f"name={name}", f"time_limit_s={limit}",
        ]  # fmt: skip

    whole = train(load_config(CI_CONFIG, overrides("whole", "0")))
    split = train(load_config(CI_CONFIG, overrides("split", "1e-9")))  # stops after step 1, the epoch's last
    stopped = torch.load(split / "last.pt", weights_only=True)["train_state"]
    assert (stopped["step"], stopped["epoch"], stopped["epoch_totals"]["steps"]) == (1, 0, 1)
    resumed_config = load_config(CI_CONFIG, overrides("split", "1e-9"))
    train(resumed_config, resume=True, resume_overrides=("time_limit_s=0",))
    expected, resumed = _rows(whole), _rows(split)
    assert [int(r["step"]) for r in resumed] == [1, 2]
    for a, b in zip(expected, resumed, strict=True):
        for term in ("loss", "adds", "class"):
            assert math.isclose(float(a[term]), float(b[term]), rel_tol=1e-4), (term, a, b)
        assert float(b["images_per_s"]) > 0


def test_curves_are_drawn_on_the_first_and_last_epoch_not_every_one(fixture_data, tmp_path, monkeypatch):
    """results.csv gets every epoch; results.png (matplotlib) once a minute at most, and at the end."""
    import training.run_log
    from training.loop import train

    drawn: list[int] = []
    draw = training.run_log.plot_results

    def counted(run_dir, history, columns):
        drawn.append(len(history))
        draw(run_dir, history, columns)

    monkeypatch.setattr(training.run_log, "plot_results", counted)
    overrides = [
        f"data.root={fixture_data}", f"runs_dir={tmp_path}", "epochs=4", "batch_size=1",
        "max_steps_per_epoch=1", "data.val_split=", "name=curves",
    ]  # fmt: skip
    run_dir = train(load_config(CI_CONFIG, overrides))
    assert [int(r["epoch"]) for r in _rows(run_dir)] == [1, 2, 3, 4]
    assert drawn == [1, 4] and (run_dir / "results.png").stat().st_size > 0


@pytest.mark.slow
def test_kill_and_resume_continues_the_same_schedule(fixture_data, tmp_path):
    runs = tmp_path / "runs"
    args = [
        "--config", str(CI_CONFIG), f"data.root={fixture_data}", f"runs_dir={runs}", "epochs=3",
        "batch_size=1", "max_steps_per_epoch=3", "checkpoint_every_steps=1", "optim.schedule=cosine",
        "optim.warmup_steps=2", "data.val_split=", "--name", "resumed",
    ]  # fmt: skip
    script = _entry(tmp_path)
    killed_script = tmp_path / "killed_entry.py"
    killed_script.write_text(KILLED_ENTRY + ENTRY)
    killed = subprocess.run(
        [sys.executable, str(killed_script), *args], env={**_env(), "KILL_AFTER_STEP": "5"},
        stderr=subprocess.DEVNULL, timeout=240,
    )  # fmt: skip
    assert killed.returncode == -signal.SIGKILL
    last = runs / "resumed" / "last.pt"
    killed_at = torch.load(last, weights_only=True)["train_state"]
    assert killed_at["step"] == 5 and killed_at["epoch"] == 1  # inside epoch 2 (epoch counts those done)
    # What a killed run may leave behind: TensorBoard points flushed after its last checkpoint.
    from torch.utils.tensorboard import SummaryWriter

    stale = SummaryWriter(str(runs / "resumed"))
    for step in range(killed_at["step"] + 1, killed_at["step"] + 3):
        stale.add_scalar("train/lr", -1.0, step)
    stale.close()
    # Resume with the same command line plus a learning-rate drop from step 7 (the last epoch).
    resume_args = [*args[:-2], "optim.lr_drop_step=7", *args[-2:], "--resume"]
    subprocess.run([sys.executable, str(script), *resume_args], env=_env(), check=True, timeout=600)
    final = torch.load(last, weights_only=True)
    assert final["train_state"]["step"] == 9 and final["train_state"]["epoch"] == 3
    assert final["train_config"]["optim"]["lr_drop_step"] == 7
    rows = _rows(runs / "resumed")
    assert [int(r["step"]) for r in rows] == [3, 6, 9]
    cosine = OptimConfig(lr=1e-3, schedule="cosine", warmup_steps=2, lr_drop_step=7)
    for row in rows:
        assert math.isclose(float(row["lr"]), 1e-3 * lr_factor(int(row["step"]) - 1, 9, cosine), rel_tol=1e-6)
    # The optimiser state went on counting too: Adam's step equals the run's step count.
    adam_steps = {int(s["step"]) for s in final["optimizer"]["state"].values()}
    assert adam_steps == {9}
    # TensorBoard shows each step once: the points logged after the last checkpoint before the kill are
    # purged when the resumed run logs them again.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(runs / "resumed"))
    events.Reload()
    points = events.Scalars("train/lr")
    assert [e.step for e in points] == list(range(1, 10))
    assert all(e.value != -1.0 for e in points)  # the resumed run's, not the stale ones


def test_a_first_stop_signal_is_recorded_and_a_second_acts_as_usual():
    from training.stop_signals import StopRequests

    before = signal.getsignal(signal.SIGINT)
    with StopRequests() as requests:
        signal.raise_signal(signal.SIGTERM)
        assert requests.received is signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):  # Ctrl-C while a stop is pending: the default, at once
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.slow
def test_sigterm_to_the_process_group_stops_at_a_step_with_a_checkpoint(fixture_data, tmp_path):
    """A shutdown's SIGTERM reaches the trainer and its DataLoader worker; the run ends cleanly (exit 143)
    at a step boundary with last.pt of that step, and --resume goes on from it."""
    runs = tmp_path / "runs"
    args = [
        "--config", str(CI_CONFIG), f"data.root={fixture_data}", f"runs_dir={runs}", "epochs=1000",
        "batch_size=1", "max_steps_per_epoch=3", "data.val_split=", "data.workers=1", "--name", "stopped",
    ]  # fmt: skip
    script = _entry(tmp_path)
    process = subprocess.Popen(
        [sys.executable, str(script), *args], env=_env(), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
        text=True, start_new_session=True,
    )  # fmt: skip
    try:
        started = process.stdout.readline()  # printed once the stop handler is in place
        assert "3000 steps" in started, started
        time.sleep(3.0)  # a few steps in
        os.killpg(process.pid, signal.SIGTERM)
        out, _ = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 128 + signal.SIGTERM, out
    state = torch.load(runs / "stopped" / "last.pt", weights_only=True)["train_state"]
    assert 0 < state["step"] < 3000
    assert f"stopped after step {state['step']} of 3000 (SIGTERM); last.pt written" in out
    assert state["batches_in_epoch"] == state["step"] - 3 * state["epoch"]
    # resumed with a nearer end: it goes on from the stop to the end of the next epoch
    resumed = [*args[:-2], f"epochs={state['epoch'] + 2}", *args[-2:], "--resume"]
    result = subprocess.run(
        [sys.executable, str(script), *resumed], env=_env(), capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    final = torch.load(runs / "stopped" / "last.pt", weights_only=True)["train_state"]
    assert (final["step"], final["epoch"]) == (3 * (state["epoch"] + 2), state["epoch"] + 2)


@pytest.mark.slow
def test_two_process_gloo_ddp(fixture_data, tmp_path):
    runs = tmp_path / "runs"
    command = [
        sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29533",
        str(_entry(tmp_path)), "--config", str(CI_CONFIG), f"data.root={fixture_data}", f"runs_dir={runs}",
        "epochs=1", "batch_size=1", "--name", "ddp",
    ]  # fmt: skip
    result = subprocess.run(command, env=_env(), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    # 4 images over 2 processes with batch 1: 2 steps per epoch, each seeing 2 images.
    rows = _rows(runs / "ddp")
    assert [int(r["step"]) for r in rows] == [2]
    assert "val_auc_adds" in rows[0]
    checkpoint = torch.load(runs / "ddp" / "last.pt", weights_only=True)
    assert not any(k.startswith("module.") for k in checkpoint["model"])


def _rank_of(pid: int) -> int | None:
    """The torchrun RANK in a process's environment (Linux /proc), or None."""
    try:
        environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return None
    ranks = [item[5:] for item in environ if item.startswith(b"RANK=")]
    return int(ranks[0]) if ranks else None


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs Linux /proc to find a rank's pid")
def test_ddp_ranks_stop_together_when_one_gets_sigterm(fixture_data, tmp_path):
    """SIGTERM to rank 1 alone: rank 0 learns of it through the per-step agreement and both stop at the
    same step, with last.pt of that step (a rank stopping alone would leave the other hanging)."""
    runs = tmp_path / "runs"
    command = [
        sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29534",
        str(_entry(tmp_path)), "--config", str(CI_CONFIG), f"data.root={fixture_data}", f"runs_dir={runs}",
        "epochs=2000", "batch_size=1", "data.val_split=", "--name", "ddp_stop",
    ]  # fmt: skip
    process = subprocess.Popen(
        command,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    try:
        started = process.stdout.readline()  # rank 0's start line: its handler is in place
        assert "4000 steps" in started, started
        deadline = time.time() + 60
        rank_one = None
        while rank_one is None and time.time() < deadline:
            children = Path(f"/proc/{process.pid}/task/{process.pid}/children").read_text().split()
            rank_one = next((int(pid) for pid in children if _rank_of(int(pid)) == 1), None)
            time.sleep(0.2)
        assert rank_one is not None, "rank 1 not found"
        time.sleep(3.0)  # its handler is installed before its first step; let a few steps pass
        os.kill(rank_one, signal.SIGTERM)
        out, _ = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    state = torch.load(runs / "ddp_stop" / "last.pt", weights_only=True)["train_state"]
    assert 0 < state["step"] < 4000
    assert f"stopped after step {state['step']} of 4000 (SIGTERM); last.pt written" in out, out[-2000:]


@pytest.mark.slow
def test_overfit_tiny_dataset_reaches_adds_auc_80(fixture_data, tmp_path):
    """4 images, 3 objects, no augmentation: the whole chain (matcher, losses, decoding, metric) learns."""
    runs = tmp_path / "runs"
    args = [
        "--config", str(CI_CONFIG), f"data.root={fixture_data}", f"runs_dir={runs}", "epochs=100",
        "batch_size=2", "val_every=25", "model.group_detr=1", "optim.clip_max_norm=1.0", "--name", "overfit",
    ]  # fmt: skip
    subprocess.run([sys.executable, str(_entry(tmp_path)), *args], env=_env(), check=True, timeout=1200)
    best = max(float(r["val_auc_adds"]) for r in _rows(runs / "overfit") if r.get("val_auc_adds"))
    assert best > 80, best
