"""Compose ``conf/`` with Hydra into the ``params.yaml`` that DVC tracks.

``python -m shapepose.compose [OVERRIDE ...] > params.yaml`` does what ``dvc exp run -S`` does with
Hydra enabled; the test suite checks that the committed ``params.yaml`` equals this composition.
"""

from __future__ import annotations

import sys
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf


def compose_params(overrides: list[str] | None = None, conf_dir: str | Path = "conf") -> dict:
    """The composition of ``conf/config.yaml`` under Hydra ``overrides``, as plain data."""
    with initialize_config_dir(config_dir=str(Path(conf_dir).resolve()), version_base=None):
        cfg = compose(config_name="config", overrides=list(overrides or []))
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]


def main() -> None:
    print(OmegaConf.to_yaml(OmegaConf.create(compose_params(sys.argv[1:]))), end="")


if __name__ == "__main__":
    main()
