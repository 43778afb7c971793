"""Leaderboards: ``leaderboards/<problem>.md`` regenerated from stored runs.

Each page has a provenance header (project version, date, machine, library versions,
settings and tolerances, the command), the sections the run's generators add
(:meth:`bench.generator.Generator.report_sections`) and the run's tables, each under a
one-line title so two versions of a page diff cleanly; the run's plots (the profiles among
them) are copied beside the page and linked, and the run's HTML report
(:mod:`bench.reporting.report_html`) is written beside it as ``<problem>.html``, kept under
:data:`~bench.reporting.report_html.PAGE_BUDGET` bytes; every figure is a compact PNG
(:func:`bench.reporting.png.compact_png`).

A page is reproducible only if its run's rows can be made again from a commit, so a run made
from a tree with uncommitted changes (its manifest's commit ends ``+dirty``), or where git
gave no commit, is refused; with ``allow_dirty`` its page is written with a warning at the
top (:func:`bench.reporting.report.unreproducible`).

A page can carry two more runs of its problem: a run of the shifted split, whose comparison
with the page's run ends the page (Table 7), and a run of the test split that holds a sweep
of one setting (a front config, :mod:`bench.reporting.front`), whose quality-latency front
(Table 6 and its figure) joins the page's tables.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from pydantic import ValidationError

from bench.errors import BenchError
from bench.io import make_folder, write_atomic
from bench.reporting import front, shift, table_text
from bench.reporting.plot import plot_run
from bench.reporting.png import compact_file
from bench.reporting.report import (
    answer_sections,
    plugin_sections,
    provenance,
    run_report,
    unreproducible,
    warn_on_stderr,
)
from bench.reporting.report_html import PAGE_BUDGET, write_page
from bench.running.config import MANIFEST, RESULTS, Manifest
from bench.running.store import read_manifest
from bench.settings import error_line


def newest_runs(results: Path, on_warning: Callable[[str], None] | None = None,
                split: str = "test") -> dict[str, Path]:
    """The newest finished run of each problem under ``results`` on ``split`` (the test
    problems; ``shifted``: the runs a page compares with); a run whose manifest does not read
    is passed over (with a warning: one damaged run does not hide the others)."""
    found: dict[str, tuple[str, Path]] = {}
    for file in sorted(results.glob(f"*/{MANIFEST}")):
        if not (file.parent / RESULTS).is_file():
            continue
        try:
            manifest = Manifest.model_validate_json(file.read_bytes())
        except (ValidationError, ValueError, OSError) as err:
            if on_warning:
                on_warning(f"{file} is corrupt ({error_line(err)}); run passed over")
            continue
        if manifest.config.split != split:
            continue
        stamp = manifest.finished or ""
        if manifest.config.problem not in found or stamp > found[manifest.config.problem][0]:
            found[manifest.config.problem] = (stamp, file.parent)
    return {problem: path for problem, (_, path) in sorted(found.items())}


def render(run_dir: Path, out_dir: Path, on_warning: Callable[[str], None] | None = None,
           warning: str | None = None, shifted: Path | None = None,
           swept: Path | None = None) -> tuple[str, str]:
    """(problem, markdown) of the leaderboard page for one run; copies its plots and writes
    the run's HTML report beside the page, ``<problem>.html``; ``warning`` (the run cannot be
    reproduced) at the top of both; ``shifted``: a run of the problem's shifted split, whose
    comparison with this run (:mod:`bench.reporting.shift`) the page ends with; ``swept``: a
    run of the problem that holds a sweep, whose front (Table 6, ``front.png``) the page
    adds, each table's title naming that run."""
    report = run_report(run_dir, on_warning or warn_on_stderr)
    if shifted is not None:
        other = run_report(shifted, on_warning or warn_on_stderr)
        if not shift.partners([report, other]):
            raise BenchError(f"run {shifted} is not a shifted run of {run_dir}'s problem and "
                             "problem settings")
        shift.with_comparisons([report, other])
    front_lines: list[str] = []
    if swept is not None:
        sweep = run_report(swept, on_warning or warn_on_stderr)
        run = sweep.manifest
        tables = [(f"{title}, from run {run.run_id}", header, cells)
                  for title, header, cells in front.front_tables(sweep.front)]
        report = dataclasses.replace(report, tables=[*report.tables, *tables],
                                     front=sweep.front)
        front_lines = [f"- the front (Table 6): run `{run.run_id}` of the same problem, "
                       f"{run.config.problems} problems x {run.config.per_problem}, commit "
                       f"{run.git_commit or 'unknown'}, `{run.command}`"]
    problem = report.problem
    plots = plot_run(run_dir, report)
    sections = [*answer_sections(report), *plugin_sections(report)]
    page = write_page(report, out_dir / f"{problem.name}.html", plots, sections=sections,
                      generated_by="bench leaderboard", budget=PAGE_BUDGET, warning=warning)
    size = page.stat().st_size
    if size >= PAGE_BUDGET and on_warning:
        on_warning(f"{page} is {size} bytes with no instance drawn, over the {PAGE_BUDGET}"
                   "-byte budget: the run's other figures alone take that much")
    image_dir = out_dir / "img"
    make_folder(image_dir)
    links = []
    for file in plots:
        target = image_dir / f"{problem.name}-{file.name}"
        write_atomic(target, compact_file(file) if file.suffix == ".png" else file.read_bytes())
        links.append(f"![{problem.name} {file.stem}](img/{target.name})")
    header = [f"# Leaderboard: {problem.name}", "",
              *([f"> **Warning: {warning}.**", ""] if warning else []),
              "Generated by `bench leaderboard` from the rows of one run; do not edit by hand.",
              "", f"The same run as one page to click through (sortable tables, the profiles, "
              f"every generator's samples for one instance): [{page.name}]({page.name}), a "
              "self-contained HTML file; open it in a browser.",
              "", *(f"- {line}" for line in provenance(report)), *front_lines, ""]
    body = "".join(f"{section}\n\n" for section in sections)
    body += table_text.render_markdown(report.tables)
    return problem.name, "\n".join(header) + "\n" + body + "\n" + "\n\n".join(links) + "\n"


def write_leaderboards(results: Path, out_dir: Path, runs: list[str] | None = None,
                       on_warning: Callable[[str], None] | None = None,
                       allow_dirty: bool = False) -> list[Path]:
    """The leaderboard pages of ``runs`` (default: the newest finished run of each problem
    under ``results``) in ``out_dir``. A run that cannot be reproduced from a commit is
    refused (one BenchError naming it and its commit) unless ``allow_dirty``: then its
    pages carry the warning."""
    if runs:
        chosen = [Path(r) for r in runs]
    else:  # the newest test run of each problem, and the newest shifted run of those
        tested = newest_runs(results, on_warning)
        chosen = [*tested.values(), *(run_dir for problem, run_dir in newest_runs(
            results, on_warning, "shifted").items() if problem in tested)]
    if not chosen:
        raise BenchError(f"no finished run of the test split under {results} (a leaderboard "
                         "reports the test problems); make one with bench run, or name runs "
                         "with --run")
    named: dict[Path, Path] = {}
    for run_dir in chosen:  # a run named twice (or by two paths) is one page
        named.setdefault(run_dir.resolve(), run_dir)
    chosen = list(named.values())
    # a run that does not read, or cannot be reproduced, is an error before any folder is made
    manifests = {run_dir: read_manifest(run_dir) for run_dir in chosen}
    shifted = _shifted_partners(manifests, bool(runs))
    swept = _front_partners(manifests)
    partners = [*shifted.values(), *swept.values()]
    chosen = [run_dir for run_dir in chosen if run_dir not in partners]
    by_problem: dict[str, Path] = {}
    for run_dir in chosen:
        manifest = manifests[run_dir]
        other = by_problem.setdefault(manifest.config.problem, run_dir)
        if other != run_dir:  # their pages would be one file, the first written over
            raise BenchError(f"runs {other} and {run_dir} are both of problem "
                             f"{manifest.config.problem}: a leaderboard page shows one run per "
                             "problem; pass one of them")
    warnings = {run_dir: unreproducible(manifest) for run_dir, manifest in manifests.items()}
    refused = [(run_dir, why) for run_dir, why in warnings.items() if why]
    if refused and not allow_dirty:
        runs_said = "; ".join(f"run {run_dir} was {why}" for run_dir, why in refused)
        raise BenchError(f"{runs_said}; commit the changes and make the run again with bench "
                         "run, or pass --allow-dirty to write the page with this warning")
    for run_dir, why in refused:
        if on_warning:
            on_warning(f"run {run_dir} was {why}; its pages say so at the top")
    make_folder(out_dir)
    written = []
    for run_dir in chosen:
        problem_name = manifests[run_dir].config.problem
        partner, sweep = shifted.get(problem_name), swept.get(problem_name)
        why = next((warnings[r] for r in (run_dir, partner, sweep)
                    if r is not None and warnings[r]), None)
        problem, text = render(run_dir, out_dir, on_warning, why, partner, sweep)
        target = out_dir / f"{problem}.md"
        write_atomic(target, text.encode())
        written.append(target)
    return written


def _shifted_partners(manifests: dict[Path, Manifest], named: bool) -> dict[str, Path]:
    """The shifted run of each problem among ``manifests``, which its test run's page
    compares with; one clear error for a named shifted run without a test run of its problem,
    or for two shifted runs of one problem (a run passed over when the runs were found)."""
    out: dict[str, Path] = {}
    tested = {m.config.problem for m in manifests.values() if m.config.split != "shifted"}
    for run_dir, manifest in manifests.items():
        if manifest.config.split != "shifted":
            continue
        problem = manifest.config.problem
        if problem not in tested:
            if named:
                raise BenchError(f"run {run_dir} is of the shifted split: a leaderboard page "
                                 f"compares it with a test run of {problem}; pass one too")
            continue
        if problem in out:
            raise BenchError(f"runs {out[problem]} and {run_dir} are both shifted runs of "
                             f"{problem}: a page compares one with its test run; pass one")
        out[problem] = run_dir
    return out


def _front_partners(manifests: dict[Path, Manifest]) -> dict[str, Path]:
    """The run that holds a sweep (:func:`bench.reporting.front.sweeps`) of each problem with
    two runs of the test split among ``manifests``, exactly one of which holds one: the other
    run's page adds its front."""
    tested: dict[str, list[Path]] = {}
    for run_dir, manifest in manifests.items():
        if manifest.config.split != "shifted":
            tested.setdefault(manifest.config.problem, []).append(run_dir)
    out: dict[str, Path] = {}
    for problem, runs in tested.items():
        swept = [run_dir for run_dir in runs if front.sweeps(
            manifests[run_dir].plugins.get("generator", {}), manifests[run_dir].generators)]
        if len(runs) == 2 and len(swept) == 1:
            out[problem] = swept[0]
    return out
