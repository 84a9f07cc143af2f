"""The README's results section, regenerated from the report tables.

``python -m shapepose.reporting.readme [README.md] [reports/tables]`` replaces the text between
``<!-- results:begin -->`` and ``<!-- results:end -->`` with the Markdown tables and links to the
main figures. Running it twice gives the same file.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from shapepose.atomic import atomic_path
from shapepose.errors import DataError, stage_main

BEGIN = "<!-- results:begin -->"
END = "<!-- results:end -->"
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


def update_readme(readme_path: str | Path, tables_dir: str | Path) -> bool:
    """Replace the results section of ``readme_path``; True when the file changed."""
    readme_path, tables_dir = Path(readme_path), Path(tables_dir)
    if not readme_path.is_file():
        raise DataError(f"{readme_path}: not found")
    text = readme_path.read_text(encoding="utf-8")
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise DataError(f"{readme_path}: expected one '{BEGIN}' line followed by one '{END}' line "
                        f"around the results section (found {text.count(BEGIN)} and "
                        f"{text.count(END)})")
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    body = results_section(tables_dir, readme_path.parent)
    new = f"{head}{BEGIN}\n\n{body}\n{END}{tail}"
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
    print(f"{args.readme}: results section {'updated' if changed else 'already up to date'}")


if __name__ == "__main__":
    stage_main(main)
