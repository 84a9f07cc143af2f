"""DVC stage `report`: the paper's tables (reports/tables/) and figures (reports/figures/)."""

from __future__ import annotations

from shapepose.config import load_params
from shapepose.errors import stage_main
from shapepose.reporting.figures import write_figures
from shapepose.reporting.tables import build_tables, write_tables


def main() -> None:
    cfg = load_params()
    tables = build_tables(cfg.variants, "metrics", cfg.data.name)
    write_tables(tables, "reports/tables")
    print(f"wrote {len(tables)} tables (md, tex, csv) to reports/tables/")
    paths = write_figures(cfg.variants, cfg.report.qualitative_variant, cfg.data.root,
                          "reports/figures", "metrics", "data")
    print(f"wrote {len(paths)} figures: {', '.join(str(p) for p in paths)}")


if __name__ == "__main__":
    stage_main(main)
