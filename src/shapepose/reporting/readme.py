"""The README's generated sections, regenerated from the files in ``reports/``.

``python -m shapepose.reporting.readme [README.md] [reports/tables]`` replaces the text between
``<!-- results:begin -->`` and ``<!-- results:end -->`` with the Markdown tables and links to the
main figures, and the text between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->`` with
``reports/`` files for each of :data:`FILE_BLOCKS` whose markers the README has (the per-stage wall
times of ``scripts/repro.py``, the claims of ``scripts/seed_sweep.py``), so that no figure
is pasted by hand. Running it twice gives the same file.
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
FILE_BLOCKS = (("stage-times", "stage_times.md"), ("claims", "seed_sweep.md"))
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
        raise DataError(f"{path}: not found (the README has its markers; run the script that "
                        "writes it, see the README)")
    return path.read_text(encoding="utf-8").strip() + "\n"


def update_readme(readme_path: str | Path, tables_dir: str | Path) -> bool:
    """Replace the generated sections of ``readme_path``; True when the file changed."""
    readme_path, tables_dir = Path(readme_path), Path(tables_dir)
    if not readme_path.is_file():
        raise DataError(f"{readme_path}: not found")
    text = readme_path.read_text(encoding="utf-8")
    new = replace_block(text, BEGIN, END, lambda: results_section(tables_dir, readme_path.parent),
                        readme_path)
    for name, file_name in FILE_BLOCKS:
        begin, end = markers(name)
        if begin in new or end in new:
            new = replace_block(new, begin, end, lambda: file_block(tables_dir.parent / file_name),
                                readme_path)
    if new == text:
        return False
    with atomic_path(readme_path) as tmp:
        tmp.write_text(new, encoding="utf-8")
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("readme", nargs="?", default="README.md")
    parser.add_argument("tables_dir", nargs="?", default="reports/tables")
    args = parser.parse_args()
    changed = update_readme(args.readme, args.tables_dir)
    print(f"{args.readme}: generated sections {'updated' if changed else 'already up to date'}")


if __name__ == "__main__":
    stage_main(main)
