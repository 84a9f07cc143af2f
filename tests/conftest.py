"""Shared pytest fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import fixtures_objectnet3d
import pytest
import torch
import torch._dynamo  # noqa: F401  (before any EGL context: see below)
from fixtures_pascal3d import Fixture, build_fixture

# Mesa's EGL (llvmpipe) and Triton each load an LLVM. Once a test has rendered with moderngl, the
# first import of torch._dynamo (which an optimiser step triggers, and which imports Triton) dies
# with a segmentation fault in that worker; imported first, both live side by side. One process
# running tests/test_figures.py and then tests/test_stage2_probe.py crashed that way.


@pytest.fixture(scope="session", autouse=True)
def _share_the_cores() -> None:
    """Under pytest-xdist, each worker's torch gets its share of the cores: oversubscribed OpenMP
    threads spin and slow every worker down."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))


@pytest.fixture(scope="session")
def pascal_fixture(tmp_path_factory: pytest.TempPathFactory) -> Fixture:
    """A tiny PASCAL3D+-format root, shared read-only by the tests that only read it."""
    return build_fixture(tmp_path_factory.mktemp("pascal3d") / "PASCAL3D+_release1.1")


@pytest.fixture
def fresh_pascal(tmp_path: Path) -> Fixture:
    """A private copy of the tiny root, for tests that break it."""
    return build_fixture(tmp_path / "PASCAL3D+_release1.1")


@pytest.fixture(scope="session")
def objectnet3d_fixture(tmp_path_factory: pytest.TempPathFactory) -> fixtures_objectnet3d.Fixture:
    """A tiny ObjectNet3D root, shared read-only by the tests that only read it."""
    return fixtures_objectnet3d.build_fixture(tmp_path_factory.mktemp("objectnet3d") / "ObjectNet3D")


@pytest.fixture
def fresh_objectnet3d(tmp_path: Path) -> fixtures_objectnet3d.Fixture:
    """A private copy of the tiny ObjectNet3D root, for tests that break it."""
    return fixtures_objectnet3d.build_fixture(tmp_path / "ObjectNet3D")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Files with end-to-end (`slow`) tests first, the longest first, so that pytest-xdist starts
    them at once instead of leaving one worker alone with them at the end."""
    slow: dict[Path, int] = {}
    for item in items:
        if item.get_closest_marker("slow"):
            slow[item.path] = slow.get(item.path, 0) + 1
    items.sort(key=lambda item: -slow.get(item.path, 0))
