"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest
from fixtures_pascal3d import Fixture, build_fixture


@pytest.fixture(scope="session")
def pascal_fixture(tmp_path_factory: pytest.TempPathFactory) -> Fixture:
    """A tiny PASCAL3D+-format root, shared read-only by the tests that only read it."""
    return build_fixture(tmp_path_factory.mktemp("pascal3d") / "PASCAL3D+_release1.1")


@pytest.fixture
def fresh_pascal(tmp_path: Path) -> Fixture:
    """A private copy of the tiny root, for tests that break it."""
    return build_fixture(tmp_path / "PASCAL3D+_release1.1")
