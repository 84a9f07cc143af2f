"""Errors that reach the user, and the wrapper that turns them into one clear line and an exit code."""

from __future__ import annotations

import sys
from collections.abc import Callable


class ConfigError(ValueError):
    """A bad value in params.yaml or a bad stage argument; the message names the key and what was
    expected."""


class DataError(ValueError):
    """Bad input data; the message names the file, the field and what was expected."""


def stage_main(fn: Callable[[], None]) -> None:
    """Run a stage's ``main``: a :class:`ConfigError` or :class:`DataError` prints one line and
    exits with status 2 instead of a traceback."""
    try:
        fn()
    except (ConfigError, DataError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
