"""A failing writer leaves the previous output (or nothing), never a half-written one."""

from __future__ import annotations

from pathlib import Path

import pytest

from shapepose.atomic import atomic_path


def test_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_failed_directory_write_leaves_nothing(tmp_path: Path) -> None:
    target = tmp_path / "outdir"
    with pytest.raises(RuntimeError):
        with atomic_path(target, directory=True) as tmp:
            (tmp / "a.npy").write_bytes(b"x")
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


def test_directory_replaces_the_previous_one(tmp_path: Path) -> None:
    target = tmp_path / "outdir"
    target.mkdir()
    (target / "stale").write_text("x")
    with atomic_path(target, directory=True) as tmp:
        (tmp / "fresh").write_text("y")
    assert sorted(p.name for p in target.iterdir()) == ["fresh"]
    assert oct(target.stat().st_mode & 0o777) != "0o700"
