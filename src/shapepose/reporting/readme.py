"""The generated sections of the README and of the docs pages, regenerated from ``reports/``.

``python -m shapepose.reporting.readme [README.md] [reports/tables] [--docs docs]`` replaces, in the
README, the text between ``<!-- results:begin -->`` and ``<!-- results:end -->`` with the Markdown
tables and links to the main figures, and the text between ``<!-- NAME:begin -->`` and
``<!-- NAME:end -->`` with ``reports/`` files for each of :data:`FILE_BLOCKS` whose markers it has
(the per-stage wall times of ``scripts/repro.py``, the claims of ``scripts/seed_sweep.py`` and of
``scripts/regime_study.py``). Every
``*.md`` page of the docs folder (``docs/`` beside the README unless ``--docs`` names another) that
carries any of those markers is regenerated the same way, its figure links relative to its own
folder; a page without markers is left alone. So no figure is pasted by hand. Every page is
checked before any is written, and running it twice gives the same files.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from pathlib import Path

from shapepose.atomic import atomic_path
from shapepose.errors import DataError, stage_main


def markers(name: str) -> tuple[str, str]:
    """The begin and end lines of the generated block ``name``."""
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


BEGIN, END = markers("results")
FILE_BLOCKS = (("stage-times", "stage_times.md"), ("claims", "seed_sweep.md"),
               ("regimes", "claims_by_regime.md"))
SECTIONS = (("pose_ablation", "Pose ablation (paper Table 3)"),
            ("retrieval_comparison", "Shape retrieval (paper Table 2)"),
            ("pose_comparison", "Pose estimation per category (paper Table 1)"),
            ("error_analysis", "Error analysis (paper Table 4)"),
            ("robustness", "Robustness: the appearance-shifted split"),
            ("embedding", "Stage I embedding networks"),
            ("embedding_pose", "Stage I pose head per category"))
FIGURES = (("qualitative", "Qualitative results"), ("error_cdf", "Rotation error CDF"),
           ("failures_pose", "Pose failures"), ("failures_retrieval", "Retrieval failures"),
           ("embedding_space", "Embedding space"), ("training_curves", "Training curves"))


def results_section(tables_dir: Path, relative_to: Path) -> str:
    """The Markdown between the markers: the tables, then links to the figures that exist
    (``tables_dir/../figures/``), with paths relative to ``relative_to`` (the README's folder)."""
    parts = []
    for name, heading in SECTIONS:
        path = tables_dir / f"{name}.md"
        if not path.is_file():
            raise DataError(f"{path}: not found (run the report stage: `dvc repro report`)")
        parts.append(f"### {heading}\n\n{path.read_text(encoding='utf-8').strip()}\n")
    links = []
    for name, title in FIGURES:
        path = tables_dir.parent / "figures" / f"{name}.png"
        if path.is_file():
            link = Path(os.path.relpath(path.resolve(), relative_to.resolve())).as_posix()
            links.append(f"![{title}]({link})")
    if links:
        parts.append("### Figures\n\n" + "\n\n".join(links) + "\n")
    return "\n".join(parts)


def replace_block(text: str, begin: str, end: str, body: Callable[[], str], where: Path) -> str:
    """``text`` with what lies between its one ``begin`` and one ``end`` line replaced by
    ``body()``, which is called only once the markers are found good (else a DataError naming
    ``where``)."""
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise DataError(f"{where}: expected one '{begin}' line followed by one '{end}' line "
                        f"around a generated section (found {text.count(begin)} and "
                        f"{text.count(end)})")
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    return f"{head}{begin}\n\n{body()}\n{end}{tail}"


def file_block(path: Path) -> str:
    """A ``reports/`` file as the body of its block."""
    if not path.is_file():
        raise DataError(f"{path}: not found (a page carries its block's markers; run the script "
                        "that writes it: scripts/repro.py --out, scripts/seed_sweep.py, "
                        "scripts/regime_study.py report)")
    return path.read_text(encoding="utf-8").strip() + "\n"


def block_names(text: str) -> list[str]:
    """The generated blocks whose begin or end marker ``text`` carries."""
    return [name for name in ("results", *(n for n, _ in FILE_BLOCKS))
            if any(marker in text for marker in markers(name))]


def regenerate(text: str, path: Path, tables_dir: Path, require_results: bool) -> str:
    """``text`` (the file ``path``) with each generated block it carries replaced; the results
    block must be there when ``require_results`` (the README)."""
    new = text
    if require_results or "results" in block_names(text):
        new = replace_block(new, BEGIN, END, lambda: results_section(tables_dir, path.parent), path)
    for name, file_name in FILE_BLOCKS:
        begin, end = markers(name)
        if begin in new or end in new:
            new = replace_block(new, begin, end, lambda: file_block(tables_dir.parent / file_name),
                                path)
    return new


def write_if_changed(path: Path, text: str, new: str) -> bool:
    """Write ``new`` over ``path`` (atomically) unless it equals its current ``text``; True when
    it wrote."""
    if new == text:
        return False
    with atomic_path(path) as tmp:
        tmp.write_text(new, encoding="utf-8")
    return True


def doc_pages(docs_dir: str | Path) -> list[Path]:
    """The ``*.md`` pages of ``docs_dir`` (sorted; none when it does not exist) that carry the
    markers of a generated block."""
    docs_dir = Path(docs_dir)
    if not docs_dir.is_dir():
        return []
    return [p for p in sorted(docs_dir.glob("*.md"))
            if block_names(p.read_text(encoding="utf-8"))]


def update_all(readme_path: str | Path, tables_dir: str | Path,
               docs_dir: str | Path | None = None) -> dict[Path, bool]:
    """Regenerate the README and every docs page with markers (``docs_dir``, by default ``docs/``
    beside the README); each file mapped to whether it changed. Every file is regenerated in
    memory first, so a bad marker or a missing report anywhere leaves all of them untouched."""
    readme_path, tables_dir = Path(readme_path), Path(tables_dir)
    if not readme_path.is_file():
        raise DataError(f"{readme_path}: not found")
    docs_dir = readme_path.parent / "docs" if docs_dir is None else Path(docs_dir)
    pages = [(readme_path, True), *((p, False) for p in doc_pages(docs_dir))]
    texts = {path: path.read_text(encoding="utf-8") for path, _ in pages}
    new = {path: regenerate(texts[path], path, tables_dir, required) for path, required in pages}
    return {path: write_if_changed(path, texts[path], new[path]) for path, _ in pages}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("readme", nargs="?", default="README.md")
    parser.add_argument("tables_dir", nargs="?", default="reports/tables")
    parser.add_argument("--docs", default=None,
                        help="folder whose *.md pages with generated blocks are regenerated too "
                             "(default: docs/ beside the README)")
    args = parser.parse_args()
    for path, changed in update_all(args.readme, args.tables_dir, args.docs).items():
        print(f"{path}: generated sections {'updated' if changed else 'already up to date'}")


if __name__ == "__main__":
    stage_main(main)
