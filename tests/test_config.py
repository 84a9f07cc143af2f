"""The committed params.yaml is the composition of conf/, and the schema rejects bad values."""

from __future__ import annotations

import dataclasses
import re
import typing
from pathlib import Path
from typing import Any

import pytest
import yaml
from omegaconf import MISSING

from shapepose.compose import compose_params
from shapepose.config import (Config, embedding_from_argv, from_container, load_params, validate,
                              variant_targets)
from shapepose.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_params_yaml_is_the_composition_of_conf() -> None:
    committed = yaml.safe_load((ROOT / "params.yaml").read_text())
    assert committed == compose_params(conf_dir=ROOT / "conf")


@pytest.mark.parametrize("profile", ["smoke", "cpu", "paper", "large"])
def test_every_profile_composes_and_validates(profile: str) -> None:
    cfg = from_container(compose_params([f"profile={profile}"], conf_dir=ROOT / "conf"))
    validate(cfg)
    assert cfg.profile == profile


def _schema_defaults(cls: type, prefix: str = "") -> dict[str, Any]:
    """Every leaf key of a schema dataclass and its default (MISSING when it has none); the rows
    of ``variants`` are checked against the ``Variant`` dataclass."""
    hints = typing.get_type_hints(cls)
    leaves: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind):
            leaves.update(_schema_defaults(kind, f"{prefix}{f.name}."))
        elif typing.get_origin(kind) is dict and dataclasses.is_dataclass(typing.get_args(kind)[1]):
            leaves[f"{prefix}{f.name}"] = f.default
            leaves.update(_schema_defaults(typing.get_args(kind)[1], f"{prefix}{f.name}.*."))
        else:
            leaves[f"{prefix}{f.name}"] = f.default
    return leaves


def _composed_leaves(raw: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    leaves: dict[str, Any] = {}
    for key, value in raw.items():
        name = f"{prefix}{key}"
        if name == "variants":
            leaves[name] = value
            for row in value.values():
                leaves.update(_composed_leaves(row, "variants.*."))
        elif isinstance(value, dict):
            leaves.update(_composed_leaves(value, f"{name}."))
        else:
            leaves[name] = value
    return leaves


@pytest.mark.parametrize("overrides", [[], ["profile=smoke"], ["profile=paper"], ["data=pascal3d"]])
def test_schema_and_conf_agree_on_keys_and_conf_alone_holds_defaults(overrides: list[str]) -> None:
    """conf/ is the one source of truth: the schema types exactly the keys conf/ composes to, and
    any default it carries equals conf/'s value (today it carries none)."""
    schema = _schema_defaults(Config)
    composed = _composed_leaves(compose_params(overrides, conf_dir=ROOT / "conf"))
    assert sorted(schema) == sorted(composed)
    for key, default in schema.items():
        assert default is MISSING or default == composed[key], (key, default, composed[key])


def test_a_missing_key_is_named(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda r: r["regressor"].pop("lr"))
    assert "regressor.lr" in msg and "missing mandatory value" in msg


def test_pascal3d_requires_a_root() -> None:
    raw = compose_params(["data=pascal3d"], conf_dir=ROOT / "conf")
    with pytest.raises(ConfigError, match="data.root"):
        validate(from_container(raw))


@pytest.mark.parametrize("data", ["objectnet3d", "objectnet3d_novel"])
def test_objectnet3d_composes_with_its_100_categories(data: str, tmp_path: Path) -> None:
    cfg = from_container(compose_params([f"data={data}", f"data.root={tmp_path}"],
                                        conf_dir=ROOT / "conf"))
    validate(cfg, check_root=True)
    assert cfg.data.name == "objectnet3d" and len(cfg.data.categories) == 100
    assert len(cfg.data.novel_categories) == (20 if data.endswith("novel") else 0)


@pytest.mark.parametrize("data, overrides, key", [
    ("pascal3d", ["data.categories=[car,bed]"], "data.categories"),
    ("objectnet3d", ["data.categories=[car,person]"], "data.categories"),
    ("objectnet3d", ["data.categories=[car,bed]", "data.novel_categories=[chair]"],
     "data.novel_categories"),
    ("objectnet3d", ["data.categories=[car]", "data.novel_categories=[car]"],
     "data.novel_categories"),
])
def test_categories_must_belong_to_the_dataset(data: str, overrides: list[str], key: str,
                                               tmp_path: Path) -> None:
    raw = compose_params([f"data={data}", f"data.root={tmp_path}", *overrides],
                         conf_dir=ROOT / "conf")
    with pytest.raises(ConfigError, match=rf"'{key}' must be") as info:
        validate(from_container(raw))
    assert "\n" not in str(info.value)


def _bad(tmp_path: Path, mutate) -> str:
    raw = compose_params(["profile=smoke"], conf_dir=ROOT / "conf")
    mutate(raw)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError) as info:
        load_params(path, check_root=True)
    return str(info.value)


def test_unknown_key_is_named(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda r: r["regressor"].update(learning_rate=1))
    assert "regressor.learning_rate" in msg


def test_wrong_type_is_named(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda r: r["regressor"].update(epochs="many"))
    assert "regressor.epochs" in msg


def test_nonpositive_bins_are_rejected(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda r: r["variants"]["full-b32"].update(bins=0))
    assert "variants.full-b32.bins" in msg


def test_bins_not_generated_are_rejected(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda r: r["variants"]["full-b32"].update(bins=64))
    assert "bins.sizes" in msg


def test_unknown_variant_embedding_is_rejected(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda r: r["variants"].update({"x-b32": {"embedding": "joint", "bins": 32,
                                                                               "targets": "data/targets/joint"}}))
    assert "variants.x-b32.embedding" in msg


@pytest.mark.parametrize("row", [{"embedding": "disentangled", "bins": 32, "targets": "data/targets"},
                                 {"embedding": "none", "bins": 32, "targets": "data/targets/disentangled"}])
def test_variant_targets_must_be_where_its_embedding_is(row: dict, tmp_path: Path) -> None:
    """The dependency DVC tracks must be the folder train_regressor reads (or, for none, the table)."""
    msg = _bad(tmp_path, lambda r: r["variants"].update({"x-b32": row}))
    assert "variants.x-b32.targets" in msg and repr(variant_targets(row["embedding"])) in msg


def test_variant_without_targets_is_named(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda r: r["variants"].update({"x-b32": {"embedding": "none", "bins": 32}}))
    assert "targets" in msg


def test_embedding_not_trained_is_rejected(tmp_path: Path) -> None:
    def mutate(r):
        r["embedding"]["kinds"] = ["disentangled"]
    msg = _bad(tmp_path, mutate)
    assert "variants.entangled-b32.embedding" in msg


def test_missing_data_root_is_rejected(tmp_path: Path) -> None:
    msg = _bad(tmp_path, lambda r: r["data"].update(root=str(tmp_path / "nowhere")))
    assert "data.root" in msg


def test_readme_results_are_the_committed_tables() -> None:
    """README.md's results section is generated from reports/tables/, not edited by hand."""
    from shapepose.reporting.readme import results_section

    expected = results_section(ROOT / "reports/tables", ROOT)
    assert expected in (ROOT / "README.md").read_text(), "run `make readme` after dvc repro"


def test_readme_wall_times_and_claims_are_the_committed_reports() -> None:
    """The per-stage wall times and the claims table are reports/ files, pasted by `make readme`
    into the page that carries their markers (docs/performance.md, docs/results.md)."""
    from shapepose.reporting.readme import FILE_BLOCKS, doc_pages, file_block, markers, replace_block

    pages = [ROOT / "README.md", *doc_pages(ROOT / "docs")]
    for name, file_name in FILE_BLOCKS:
        carriers = [page for page in pages if markers(name)[0] in page.read_text()]
        assert carriers, f"no page carries the {name} block of reports/{file_name}"
        for page in carriers:
            text = page.read_text()
            pasted = replace_block(text, *markers(name),
                                   lambda: file_block(ROOT / "reports" / file_name), page)
            assert pasted == text, (f"{page.relative_to(ROOT)}'s {name} block is not "
                                    f"reports/{file_name}: run `make readme`")


@pytest.mark.parametrize("argv", [["s.py"], ["s.py", "joint"], ["s.py", "entangled", "extra"]])
def test_stage_i_scripts_reject_a_bad_embedding(argv: list[str]) -> None:
    with pytest.raises(ConfigError, match="usage: s.py EMBEDDING"):
        embedding_from_argv(argv, "s.py")
    assert embedding_from_argv(["s.py", "disentangled"], "s.py") == "disentangled"


@pytest.mark.parametrize("section, key, value, expected", [
    ("embedding", "shape_loss", "arcface", "one of ('ce', 'triplet')"),
    ("regressor", "shape_loss", "contrastive", "one of ('ce', 'triplet')"),
    ("regressor", "triplet_margin", 0.0, "> 0"),
    ("retrieval", "index", "annoy", "one of ('exact', 'flat', 'ivf', 'hnsw', 'auto')"),
    ("retrieval", "metric", "cosine", "one of ('l2', 'mahalanobis')"),
    ("synth", "models_per_category", 0, "null (PASCAL3D+'s counts times synth.cad_scale) or >= 1"),
    ("embedding", "pose_hidden", -1, ">= 0 (0: a linear pose head)"),
])
def test_large_database_keys_reject_unknown_values_in_one_line(tmp_path: Path, section: str, key: str,
                                                               value: Any, expected: str) -> None:
    msg = _bad(tmp_path, lambda r: r[section].update({key: value}))
    assert f"'{section}.{key}' must be {expected}" in msg and "\n" not in msg


def test_triplet_stage_i_needs_even_batches_and_models_per_category_needs_no_scale(tmp_path: Path) -> None:
    def odd_batch(r):
        r["embedding"].update(shape_loss="triplet", batch_size=33)
    assert "'embedding.batch_size' must be even" in _bad(tmp_path, odd_batch)

    def both(r):
        r["synth"].update(models_per_category=50, cad_scale=2)
    assert "'synth.cad_scale' must be 1 when synth.models_per_category is set" in _bad(tmp_path, both)


def test_data_parallel_needs_a_positive_count_and_no_batch_hard_triplet(tmp_path: Path) -> None:
    assert "'device.nproc' must be >= 1" in _bad(tmp_path, lambda r: r["device"].update(nproc=0))

    def triplet_ranks(r):
        r["device"]["nproc"] = 2
        r["embedding"].update(shape_loss="triplet", batch_size=32)
    assert "'device.nproc' must be 1 with embedding.shape_loss=triplet" in _bad(tmp_path, triplet_ranks)


def test_the_readme_new_variant_override_composes_and_validates() -> None:
    """The README's `dvc exp run -S '+variants....'` example is a valid variant as written."""
    overrides = re.findall(r"dvc exp run -S '(\+variants\.[^']+)'", (ROOT / "README.md").read_text())
    assert overrides, "the README shows no new-variant override"
    for override in overrides:
        cfg = from_container(compose_params([override], conf_dir=ROOT / "conf"))
        validate(cfg)
        name = override.split("=", 1)[0].removeprefix("+variants.")
        assert cfg.variants[name].targets == variant_targets(cfg.variants[name].embedding)
