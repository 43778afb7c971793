"""One finished run, read once for every report made of it: its manifest and rows, the
problem they belong to and the tables derived from them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.io import write_atomic
from bench.problem import Problem
from bench.reporting import tables
from bench.running.config import Manifest
from bench.running.runner import read_results


@dataclass
class RunReport:
    """A run's manifest, its rows (as stored and as :class:`~bench.reporting.tables.Rows`),
    its problem and the tables (title, header, cells) derived from the rows."""

    run_dir: Path
    manifest: Manifest
    table: Any  # the pyarrow table of results.parquet
    problem: Problem
    rows: tables.Rows
    tables: list[tables.Table]

    @property
    def tol(self) -> float:
        return self.problem.settings.feasibility_tol


def run_report(run_dir: Path) -> RunReport:
    """Read the run in ``run_dir``; one clear error if it is not a finished run."""
    from bench.running.registry import create_problem

    manifest, table = read_results(run_dir)
    problem = create_problem(manifest.config.problem, manifest.config.problem_settings)
    rows = tables.Rows.from_table(table)
    built = tables.all_tables(rows, manifest.generators, manifest.config.refiners or [],
                              problem.settings.feasibility_tol)
    return RunReport(run_dir=run_dir, manifest=manifest, table=table, problem=problem,
                     rows=rows, tables=built)


def write_tables_md(report: RunReport, plots: list[Path]) -> Path:
    """The run's tables as markdown in ``tables.md`` beside its rows, its plots linked."""
    text = tables.render_markdown(report.tables)
    if plots:
        text += "\n" + "\n".join(f"![{f.stem}](plots/{f.name})" for f in plots) + "\n"
    target = report.run_dir / "tables.md"
    write_atomic(target, text.encode())
    return target
