"""A folder of scans or meshes given as `--models` is converted into BOP models once, then read from the
cache while its files and the converting code stay the same."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

pytest.importorskip("trimesh")

from training.synthesis import model_folders  # noqa: E402
from training.synthesis.model_folders import CACHE_ENV, bop_models_folder  # noqa: E402


def _scans(root: Path) -> Path:
    """Two scan folders (one mesh each, metres), as `--models` takes them."""
    import trimesh

    for obj_id, extents in ((1, (0.05, 0.08, 0.1)), (2, (0.1, 0.1, 0.2))):
        folder = root / f"obj_{obj_id:06d}"
        folder.mkdir(parents=True)
        trimesh.creation.box(extents=extents).export(folder / "mesh.ply")
    return root


def _written(folder: Path) -> dict[str, float]:
    return {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}


def test_converted_models_are_cached_by_their_source_files(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    scans = _scans(tmp_path / "scans")
    with bop_models_folder(scans) as first:
        info = json.loads((first / "models_info.json").read_text())
        assert sorted(info) == ["1", "2"] and info["2"]["diameter"] == pytest.approx(1000 * math.sqrt(0.06))
        before = _written(first)
    assert first.is_dir() and first.parent == tmp_path / "cache" / "bop-models"
    with bop_models_folder(scans) as again:
        assert again == first and _written(again) == before  # read back, not written again
    with bop_models_folder(scans, only={2}) as only:
        assert only != first and sorted(json.loads((only / "models_info.json").read_text())) == ["2"]
    mesh = scans / "obj_000001" / "mesh.ply"
    stat = mesh.stat()
    os.utime(mesh, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))  # the source changed
    with bop_models_folder(scans) as changed:
        assert changed != first
    assert not list((tmp_path / "cache" / "bop-models").glob(".partial-*"))


def test_without_a_writable_cache_the_models_go_to_a_temporary_folder(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv(CACHE_ENV, str(blocker))
    with bop_models_folder(_scans(tmp_path / "scans")) as folder:
        assert (folder / "models_info.json").is_file() and not folder.is_relative_to(blocker)
    assert not folder.exists()


def test_only_the_last_used_entries_are_kept(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(model_folders, "_CACHE_ENTRIES_KEPT", 2)
    scans = _scans(tmp_path / "scans")
    entries = []
    for only in ({1}, {2}, {1, 2}):
        with bop_models_folder(scans, only=only) as folder:
            entries.append(folder)
    assert [e.is_dir() for e in entries] == [False, True, True]
