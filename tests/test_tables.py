"""The report tables: the paper's own numbers through the table code, formats, bold, errors, README."""

from __future__ import annotations

import csv
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from shapepose.categories import CATEGORIES, SHORT_NAMES
from shapepose.config import Variant, variant_targets
from shapepose.errors import DataError
from shapepose.reporting import published
from shapepose.reporting.readme import BEGIN, END, update_all
from shapepose.reporting.tables import (TABLE_NAMES, build_tables, class_mean, format_number, pose_comparison,
                                        read_eval_metrics, retrieval_comparison, to_csv, to_latex,
                                        to_markdown, write_tables)

VARIANTS = {name: Variant(embedding, bins, variant_targets(embedding)) for name, embedding, bins in (
    ("noemb-b8", "none", 8), ("entangled-b32", "entangled", 32), ("full-b32", "disentangled", 32))}
PAPER_OURS = {"med": published.POSE_MED_ERR[2].values, "acc": published.POSE_ACC_PI6[2].values,
              "top1": published.RETRIEVAL_TOP1[3].values}


def eval_metrics(variant: str, row: Variant, offset: float, dataset: str = "synth") -> dict:
    """A metrics/eval JSON in the fixed schema; full-b32 carries the paper's per-category values."""
    paper = variant == "full-b32"
    per_pose = {c: {"med_err_deg": PAPER_OURS["med"][c] if paper else 20.0 + offset + i,
                    "acc_pi6": PAPER_OURS["acc"][c] if paper else 0.5 - offset / 100, "n": 10}
                for i, c in enumerate(CATEGORIES)}
    per_ret = {c: {"top1": PAPER_OURS["top1"][c] if paper else 0.3 + offset / 100, "n": 10}
               for c in CATEGORIES}
    subset = {"n": 40, "pose": {"mean": {"med_err_deg": 15.0 + offset, "acc_pi6": 0.7},
                                "pooled": {"med_err_deg": 14.0, "acc_pi6": 0.71}},
              "retrieval": {"mean": {"top1": 0.4}, "pooled": {"top1": 0.41}}}
    retrieval = {"method": "classifier" if row.embedding == "none" else "embedding",
                 "mean": {"top1": 0.5}, "pooled": {"top1": 0.51}, "per_category": per_ret,
                 "by_classifier": {"mean": {"top1": 0.45}, "pooled": {"top1": 0.46}}}
    if row.embedding != "none":
        retrieval["by_embedding_l2"] = {"mean": {"top1": 0.55}, "pooled": {"top1": 0.56}}
    return {"variant": variant, "embedding": row.embedding, "bins": row.bins, "dataset": dataset,
            "n": {"test": 200, "default": 120},
            "pose": {"mean": {"med_err_deg": 12.0, "acc_pi6": 0.8},
                     "pooled": {"med_err_deg": 11.0 + offset, "acc_pi6": 0.81},
                     "per_category": per_pose},
            "retrieval": retrieval,
            "translation": {"median_err_xy": 0.05, "median_rel_err_z": 0.1},
            "subsets": {s: subset for s in ("default", "small", "large", "occluded", "truncated")}}


def write_metrics(root: Path, dataset: str = "synth") -> Path:
    """A metrics/ tree: eval JSONs, bin spacings, Stage I metrics."""
    metrics = root / "metrics"
    (metrics / "eval").mkdir(parents=True)
    for offset, (name, row) in enumerate(VARIANTS.items()):
        (metrics / "eval" / f"{name}.json").write_text(
            json.dumps(eval_metrics(name, row, float(offset), dataset)))
    (metrics / "bins").mkdir()
    for n, spacing in ((1, None), (8, 81.2), (32, 57.14), (72, 40.0), (576, 19.5)):
        (metrics / "bins" / f"{n}.json").write_text(json.dumps(
            {"n": n, "method": "hopf", "nn_spacing_deg": {"min": spacing, "mean": spacing,
                                                          "max": spacing},
             "random_to_nearest_deg": {"mean": 1.0, "max": 2.0}}))
    (metrics / "embedding").mkdir()
    for embedding, acc in (("disentangled", 0.9), ("entangled", 0.8)):
        (metrics / "embedding" / f"{embedding}.json").write_text(json.dumps(
            {"shape_acc_rotated": acc, "shape_retrieval_rotated_top1": acc - 0.1,
             "pose_med_err_deg": 20.0 * acc, "pose_acc_pi6": acc - 0.2}))
    return metrics


def csv_rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def test_class_means_of_the_papers_rows_match_its_printed_means():
    means = {row.method: class_mean(row.values) for row in published.POSE_MED_ERR}
    assert {m: format_number(v, 1) for m, v in means.items()} == {
        published.GRABNER: "11.5", published.STARMAP: "12.8", published.OURS: "10.3"}
    for row in published.POSE_ACC_PI6 + published.RETRIEVAL_TOP1:
        assert abs(class_mean(row.values) - row.printed_mean) <= 0.005 + 1e-9, row.method
    acc = {row.method: format_number(class_mean(row.values), 4) for row in published.POSE_ACC_PI6}
    assert acc == {published.GRABNER: "0.8133", published.STARMAP: "0.8167", published.OURS: "0.8350"}
    assert format_number(class_mean(published.RETRIEVAL_TOP1[3].values), 3) == "0.592"


def test_paper_values_fed_as_our_metrics_print_the_papers_means(tmp_path):
    tables = {t.name: t for t in build_tables(VARIANTS, write_metrics(tmp_path), "synth")}
    pose = csv_rows(to_csv(tables["pose_comparison"]))
    ours = {r["Metric"]: r for r in pose if r["Variant"] == "full-b32"}
    assert ours["MedErr"]["Mean"] == "10.3" and ours["MedErr"]["Dataset"] == "SynthPascal"
    assert ours["Acc_π/6"]["Mean"] == "0.8350"
    assert ours["MedErr"][SHORT_NAMES["boat"]] == "21.1"
    published_rows = [r for r in pose if r["Dataset"] == "PASCAL3D+"]
    assert [r["Method"] for r in published_rows] == ["Grabner et al.", "StarMap", "Ours"] * 2
    retrieval = csv_rows(to_csv(tables["retrieval_comparison"]))
    full = next(r for r in retrieval if r["Variant"] == "full-b32")
    assert full["Mean"] == "0.592" and full["Mean (embedding, L2)"] == "0.550"
    assert full["Mean (embedding, Mahalanobis)"] == "" and full["Mean (classifier)"] == "0.450"
    noemb = next(r for r in retrieval if r["Variant"] == "noemb-b8")
    assert noemb["Retrieved by"] == "classifier" and noemb["Mean (embedding, L2)"] == ""
    ablation = csv_rows(to_csv(tables["pose_ablation"]))
    assert [r["Variant"] for r in ablation if r["Dataset"] == "SynthPascal"] == list(VARIANTS)
    full_ab = next(r for r in ablation if r["Variant"] == "full-b32")
    assert (full_ab["MedErr ↓"], full_ab["Acc_π/6 ↑"], full_ab["Spacing (°)"]) == ("10.3", "0.8350", "57.1")
    assert next(r for r in ablation if r["Method"] == "Ours w/o embedding (1 bin)")["Spacing (°)"] == ""
    errors = csv_rows(to_csv(tables["error_analysis"]))
    assert len(errors) == 5 * (1 + len(VARIANTS))
    paper_default = errors[0]
    assert (paper_default["Setting"], paper_default["MedErr ↓"]) == ("Default", "10.26")


def test_bold_marks_the_best_per_column_within_each_dataset(tmp_path):
    tables = {t.name: t for t in build_tables(VARIANTS, write_metrics(tmp_path), "synth")}
    md = to_markdown(tables["pose_ablation"])
    paper = [line for line in md.splitlines() if "PASCAL3D+" in line]
    ours = [line for line in md.splitlines() if "SynthPascal" in line]
    # Published group: Ours (32 bins) has the lowest MedErr and the highest Acc, nothing else bold.
    assert [line.count("**") for line in paper] == [0] * 7 + [4]
    assert "**10.3**" in paper[-1] and "**0.8358**" in paper[-1]
    # Our group: full-b32 carries the paper's values (10.3, 0.8350): best of ours, bold separately.
    assert ["**10.3**" in line for line in ours] == [False, False, True]
    # Lower pooled MedErr wins (noemb-b8: 11.0); equal pooled Acc (0.81 everywhere) ties: all bold.
    assert "**11.0**" in ours[0] and all("**0.8100**" in line for line in ours)
    tex = to_latex(tables["pose_ablation"])
    assert r"\toprule" in tex and r"\bottomrule" in tex and r"\textbf{10.3}" in tex
    assert r"\label{table:pose_ablation}" in tex and "Ours w/o embedding (8 bins)" in tex
    embedding = to_markdown(tables["embedding"])
    assert "**0.9000**" in embedding and "**16.00**" in embedding   # higher acc, lower error


def test_tables_are_byte_identical_for_the_same_metrics(tmp_path):
    metrics = write_metrics(tmp_path)
    write_tables(build_tables(VARIANTS, metrics, "synth"), tmp_path / "a")
    write_tables(build_tables(VARIANTS, metrics, "synth"), tmp_path / "b")
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == sorted(f"{t}.{ext}" for t in TABLE_NAMES for ext in ("md", "tex", "csv"))
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_missing_categories_print_a_dash_and_leave_the_mean(tmp_path):
    metrics = write_metrics(tmp_path)
    path = metrics / "eval" / "noemb-b8.json"
    data = json.loads(path.read_text())
    for key in ("bus", "car"):
        del data["pose"]["per_category"][key]
    data["pose"]["per_category"]["boat"]["med_err_deg"] = None
    path.write_text(json.dumps(data))
    variant = read_eval_metrics(path, "noemb-b8", VARIANTS["noemb-b8"])
    row = next(r for r in csv_rows(to_csv(pose_comparison([variant]))) if r["Variant"] == "noemb-b8")
    assert row["bus"] == row["car"] == row["boat"] == ""
    kept = [20.0 + i for i, c in enumerate(CATEGORIES) if c not in ("bus", "car", "boat")]
    assert row["Mean"] == format_number(math.fsum(kept) / len(kept), 1)


def test_numbers_round_half_to_even_on_their_decimal_value():
    assert format_number(0.5925, 3) == "0.592"
    assert format_number(0.5935, 3) == "0.594"
    assert format_number(10.275, 1) == "10.3"
    assert format_number(-0.0001, 2) == "0.00"
    assert format_number(float("nan"), 2) == format_number(None, 2) == "–"


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["pose"]["mean"].pop("med_err_deg"), "'pose.mean.med_err_deg' is missing"),
    (lambda d: d["retrieval"]["per_category"].update({"cat": {"top1": 1.0}}), "unknown categories"),
    (lambda d: d["subsets"].pop("truncated"), "'subsets.truncated.n' is missing"),
    (lambda d: d["pose"]["pooled"].update({"acc_pi6": "high"}), "must be a number"),
    (lambda d: d.update({"embedding": "entangled"}), "re-run evaluate@noemb-b8"),
    (lambda d: d.update({"dataset": "pascal3d"}), "data.name is 'synth'"),
])
def test_bad_metrics_name_the_file_and_field(tmp_path, edit, message):
    metrics = write_metrics(tmp_path)
    path = metrics / "eval" / "noemb-b8.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    with pytest.raises(DataError, match="noemb-b8.json") as info:
        build_tables(VARIANTS, metrics, "synth")
    assert message in str(info.value)


def test_missing_metrics_file_is_a_clear_error(tmp_path):
    metrics = write_metrics(tmp_path)
    (metrics / "eval" / "entangled-b32.json").unlink()
    with pytest.raises(DataError, match="entangled-b32.json: not found"):
        build_tables(VARIANTS, metrics, "synth")


def test_pascal3d_metrics_are_compared_with_the_published_rows(tmp_path):
    tables = {t.name: t for t in build_tables(VARIANTS, write_metrics(tmp_path, "pascal3d"),
                                              "pascal3d")}
    md = to_markdown(tables["retrieval_comparison"])
    bold_lines = [line for line in md.splitlines() if "**0.592**" in line]
    # The paper's Ours and our full-b32 (fed the same values) tie for the best mean: both bold.
    assert len(bold_lines) == 2 and all("PASCAL3D+" in line for line in bold_lines)
    assert "Grabner et al." in retrieval_comparison([]).rows[0]


def test_readme_results_section_is_replaced_idempotently(tmp_path):
    write_tables(build_tables(VARIANTS, write_metrics(tmp_path), "synth"), tmp_path / "reports/tables")
    (tmp_path / "reports/figures").mkdir()
    (tmp_path / "reports/figures/error_cdf.png").write_bytes(b"png")
    readme = tmp_path / "README.md"
    readme.write_text(f"# Title\n\nintro\n\n{BEGIN}\nold results\n{END}\n\n## After\n")
    assert update_all(readme, tmp_path / "reports/tables")[readme] is True
    first = readme.read_text()
    assert first.startswith("# Title\n\nintro\n\n") and first.endswith(f"{END}\n\n## After\n")
    assert "old results" not in first
    assert "### Pose ablation (paper Table 3)" in first and "| Ours (32 bins)" in first
    assert "![Rotation error CDF](reports/figures/error_cdf.png)" in first
    assert "qualitative.png" not in first          # only figures that exist are linked
    assert update_all(readme, tmp_path / "reports/tables")[readme] is False
    assert readme.read_text() == first


def test_readme_file_blocks_take_the_reports_files(tmp_path):
    """A README with stage-times markers gets reports/stage_times.md between them; one without
    the claims markers needs no reports/seed_sweep.md."""
    write_tables(build_tables(VARIANTS, write_metrics(tmp_path), "synth"), tmp_path / "reports/tables")
    (tmp_path / "reports/stage_times.md").write_text("| stage | s |\n|---|---|\n| `x` | 1 |\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"{BEGIN}\n{END}\n\ntimes:\n<!-- stage-times:begin -->\nold\n"
                      "<!-- stage-times:end -->\nafter\n")
    assert update_all(readme, tmp_path / "reports/tables")[readme] is True
    text = readme.read_text()
    assert ("<!-- stage-times:begin -->\n\n| stage | s |\n|---|---|\n| `x` | 1 |\n\n"
            "<!-- stage-times:end -->\nafter\n") in text and "\nold\n" not in text
    assert update_all(readme, tmp_path / "reports/tables")[readme] is False


def test_readme_block_without_its_report_fails_clearly(tmp_path):
    write_tables(build_tables(VARIANTS, write_metrics(tmp_path), "synth"), tmp_path / "reports/tables")
    readme = tmp_path / "README.md"
    text = f"{BEGIN}\n{END}\n<!-- claims:begin -->\n<!-- claims:end -->\n"
    readme.write_text(text)
    with pytest.raises(DataError, match="seed_sweep.md: not found"):
        update_all(readme, tmp_path / "reports/tables")
    assert readme.read_text() == text


@pytest.mark.parametrize("text", ["# no markers\n", f"{END}\n{BEGIN}\n", f"{BEGIN}\n{BEGIN}\n{END}\n"])
def test_readme_without_proper_markers_fails_clearly(tmp_path, text):
    readme = tmp_path / "README.md"
    readme.write_text(text)
    with pytest.raises(DataError, match="README.md: expected one '<!-- results:begin -->'"):
        update_all(readme, tmp_path / "reports/tables")
    assert readme.read_text() == text


def test_readme_command_exits_with_one_line_on_missing_markers(tmp_path):
    (tmp_path / "README.md").write_text("# no markers\n")
    done = subprocess.run([sys.executable, "-m", "shapepose.reporting.readme", "README.md",
                           "reports/tables"], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.startswith("error: README.md: expected one") and done.stderr.count("\n") == 1


def test_objectnet3d_per_category_tables_are_transposed(tmp_path):
    """100 categories: one row per category (and the means), one column per variant; the class
    means and pooled figures stay; the PASCAL3D+ per-category rows are left out."""
    from shapepose.categories import OBJECTNET3D_CATEGORIES

    metrics = write_metrics(tmp_path, "objectnet3d")
    for k, name in enumerate(VARIANTS):
        path = metrics / "eval" / f"{name}.json"
        data = json.loads(path.read_text())
        data["pose"]["per_category"] = {c: {"med_err_deg": 10.0 + i + k, "acc_pi6": 0.5, "n": 3}
                                        for i, c in enumerate(OBJECTNET3D_CATEGORIES)}
        data["retrieval"]["per_category"] = {c: {"top1": 0.25, "n": 3}
                                             for c in OBJECTNET3D_CATEGORIES[:-1]}
        path.write_text(json.dumps(data))
    tables = {t.name: t for t in build_tables(VARIANTS, metrics, "objectnet3d")}
    pose = csv_rows(to_csv(tables["pose_comparison"]))
    assert list(pose[0]) == ["Metric", "Category", *VARIANTS]
    assert len(pose) == 2 * (100 + 2) and pose[0]["Category"] == "aero"
    mean = next(r for r in pose if r["Metric"] == "MedErr" and r["Category"] == "Mean")
    assert mean["noemb-b8"] == format_number(10.0 + 99 / 2, 1)
    assert next(r for r in pose if r["Category"] == "coffee_maker")["full-b32"] == "34.0"
    retrieval = csv_rows(to_csv(tables["retrieval_comparison"]))
    assert [r["Category"] for r in retrieval][:2] == ["Retrieved by", "aero"]
    # the categories, then Mean, Pooled and the three searches' means
    assert len(retrieval) == 1 + 99 + 5 and retrieval[0]["full-b32"] == "embedding"
    assert "coffee\\_maker" in to_latex(tables["pose_comparison"])
    ablation = csv_rows(to_csv(tables["pose_ablation"]))
    assert {r["Dataset"] for r in ablation} == {"PASCAL3D+", "ObjectNet3D"}
    with pytest.raises(DataError, match="unknown categories"):
        data["pose"]["per_category"]["person"] = data["pose"]["per_category"]["car"]
        path.write_text(json.dumps(data))
        build_tables(VARIANTS, metrics, "objectnet3d")


def test_robustness_table_sets_the_shifted_split_beside_the_default_one(tmp_path):
    metrics = write_metrics(tmp_path)
    path = metrics / "eval" / "full-b32.json"
    data = json.loads(path.read_text())
    data["shifted"] = {"n": {"test": 90, "default": 70},
                       "pose": {"mean": {"med_err_deg": 40.0, "acc_pi6": 0.4}},
                       "retrieval": {"mean": {"top1": 0.3}}}
    path.write_text(json.dumps(data))
    rows = csv_rows(to_csv({t.name: t for t in build_tables(VARIANTS, metrics, "synth")}["robustness"]))
    assert [r["Variant"] for r in rows] == ["full-b32"]          # the others have no shifted split
    row = rows[0]
    assert (row["MedErr ↓"], row["Acc_π/6 ↑"], row["MedErr shifted ↓"], row["Top-1 shifted ↑"]) == \
        ("12.0", "0.8000", "40.0", "0.300")
    assert row["Acc kept ↑"] == "0.50"


def test_stage_one_pose_per_category_and_without_symmetric_categories(tmp_path):
    metrics = write_metrics(tmp_path)
    path = metrics / "embedding" / "disentangled.json"
    data = json.loads(path.read_text())
    data["pose_per_category"] = {c: {"med_err_deg": 10.0 * (i + 1), "acc_pi6": 0.5}
                                 for i, c in enumerate(CATEGORIES)}
    data["pose_med_err_deg_asymmetric_mean"] = 42.0
    path.write_text(json.dumps(data))
    tables = {t.name: t for t in build_tables(VARIANTS, metrics, "synth")}
    rows = {r["Embedding"]: r for r in csv_rows(to_csv(tables["embedding_pose"]))}
    assert rows["disentangled"]["aero"] == "10.0" and rows["disentangled"]["tv"] == "120.0"
    assert rows["disentangled"]["Mean"] == "65.0" and rows["disentangled"]["Mean w/o symmetric"] == "42.0"
    assert not any(h.startswith("pose_per_category") for h in tables["embedding"].headers)
