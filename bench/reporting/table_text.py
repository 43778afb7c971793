"""The tables of :mod:`bench.reporting.tables` as text: each a one-line title, a header and
rows of cells (so two reports diff cleanly), and as markdown. ``bench run`` prints them,
``tables.md``, the leaderboards and the HTML report show them."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from bench.reporting import best_of_k
from bench.reporting.best_of_k import table_ks
from bench.reporting.tables import (
    Rows,
    table1,
    table1_families,
    table2,
    table2_by_violation,
    table2_failures,
    violation_bins,
)
from bench.reporting.timing import TIME_SHIFT_S


def _f(value: float, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if math.isinf(value):
        return "inf"
    return f"{value:.{digits}f}"


def _ci(interval: tuple[float, float], digits: int = 1) -> str:
    low, high = interval
    return "-" if math.isnan(low) else f"[{low:.{digits}f}, {high:.{digits}f}]"


def _models(value: tuple[float, float] | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value[0]:.{digits}f} +- {value[1]:.{digits}f}"


TABLE1_TITLE = ("Table 1: constraint violation V before refinement "
                "(feasible when V < {tol:g}; per mille)")
TABLE1_HEADER = ["rank", "generator", "samples", "V mean +- std", "V 25% quantile",
                 "feasible (per mille)", "feasible 95% CI (problems)",
                 "feasible across model seeds (mean +- 95% t)", "non-finite",
                 "sampling ms / candidate"]
TABLE1B_TITLE = ("Table 1b: V before refinement by constraint family: mean V (share of "
                 "samples where the family holds, V < {tol:g})")
TABLE2_TITLE = ("Table 2: refinement success and solve time in seconds "
                "(all attempts; success = solver converged and V < {tol:g}; shifted geometric "
                "means with shift {shift:g} s, a failure counted at the time limit, "
                "x the best pair's)")
TABLE2_HEADER = ["rank", "generator", "refiner", "samples", "success %",
                 "success 95% CI (problems)", "success across model seeds (mean +- 95% t)",
                 "time mean +- std",
                 "time 25% quantile", "time median", "median iterations",
                 "median sampling + solve", "shifted geo. mean time: x best (s)",
                 "shifted geo. mean sampling + solve: x best (s)"]
TABLE2B_TITLE = ("Table 2b: refinement success by the start's V before refinement: success % "
                 "(starts) in each range of V")
TABLE2C_TITLE = ("Table 2c: why refinement fails: failed attempts by the solver's status "
                 "(converged, V >= {tol:g}: the solver's tolerance met, not the benchmark's)")
# in this order, then any other status a plugin reports
FAILURE_STATUSES = ("infeasible", "max_iter", "time_limit", "diverged", "error", "converged")
TABLE3_TITLE = ("Table 3: beyond the paper: objective gap to the best solution found per "
                "problem (of the first refined sample, of the best of K, of every success), "
                "best-of-K success, distinct local optima per problem")
TABLE3_HEADER = ["generator", "refiner", "first sample: success %",
                 "first sample: gap median %", "first sample: gap mean %",
                 "best-of-K success %", "best of K: gap mean %", "every success: gap mean %",
                 "at best found %", "local optima per problem"]
TABLE3B_TITLE = ("Table 3b: the best of the first K refined samples: success % / mean "
                 "objective gap % / median sampling + K solves one after another (s); the "
                 "first K at which a pair reaches {baseline}'s success and gap with all its K")


def table1_cells(rows: list[dict[str, Any]]) -> list[list[str]]:
    return [[str(r["rank"]), r["generator"], str(r["samples"]),
             f"{_f(r['v_mean'])} +- {_f(r['v_std'])}", _f(r["v_q25"]),
             _f(r["feasible_permille"], 1), _ci(r["feasible_ci"]),
             _models(r["feasible_models"]), str(r["nonfinite"]), _f(r["sample_ms"], 2)]
            for r in rows]


def table1_family_cells(families: list[str], rows: list[dict[str, Any]]) -> list[list[str]]:
    return [[r["generator"], *(f"{_f(r[f][0])} ({_f(100 * r[f][1], 1)}%)" for f in families)]
            for r in rows]


def table2_cells(rows: list[dict[str, Any]]) -> list[list[str]]:
    def pct(interval: tuple[float, float]) -> tuple[float, float]:
        return (100 * interval[0], 100 * interval[1])

    return [[str(r["rank"]), r["generator"], r["refiner"], str(r["samples"]),
             _f(100 * r["success"], 1), _ci(pct(r["success_ci"])),
             _models(None if r["success_models"] is None else
                     (100 * r["success_models"][0], 100 * r["success_models"][1])),
             f"{_f(r['time_mean'], 3)} +- {_f(r['time_std'], 3)}", _f(r["time_q25"], 3),
             _f(r["time_median"], 3), _f(r["iterations_median"], 0),
             _f(r["with_sampling_median"], 3), _ratio(r["time_sgm_ratio"], r["time_sgm"]),
             _ratio(r["with_sampling_sgm_ratio"], r["with_sampling_sgm"])] for r in rows]


def _ratio(ratio: float, seconds: float) -> str:
    return "-" if math.isnan(ratio) else f"{ratio:.2f} ({seconds:.3f})"


def table2b_header(tol: float) -> list[str]:
    names = []
    for low, high in violation_bins(tol):
        if low == 0.0:
            names.append(f"V < {high:g} (feasible)")
        elif math.isinf(high):
            names.append(f"V >= {low:g} or non-finite")
        else:
            names.append(f"{low:g} <= V < {high:g}")
    return ["generator", "refiner", *names]


def table2b_cells(rows: list[dict[str, Any]]) -> list[list[str]]:
    return [[r["generator"], r["refiner"],
             *(f"{_f(100 * ok, 1)} ({n})" if n else "-" for n, ok in r["bins"])] for r in rows]


def table2c(rows: list[dict[str, Any]], tol: float) -> Table:
    """Table 2c's (title, header, cells): a column per status that some failure has."""
    seen = {status for r in rows for status in r["by_status"]}
    statuses = [s for s in FAILURE_STATUSES if s in seen] + sorted(seen - set(FAILURE_STATUSES))
    names = [f"converged, V >= {tol:g}" if s == "converged" else (s or "no status")
             for s in statuses]
    cells = [[r["generator"], r["refiner"], str(r["attempts"]),
              f"{r['failed']} ({_f(100 * r['failed'] / r['attempts'], 1)}%)",
              *(str(r["by_status"].get(s, 0)) for s in statuses)] for r in rows]
    return (TABLE2C_TITLE.format(tol=tol), ["generator", "refiner", "attempts", "failed",
                                            *names], cells)


def table3_cells(rows: list[dict[str, Any]],
                 by_k: Mapping[tuple[str, str], dict[str, Any]]) -> list[list[str]]:
    cells = []
    for r in rows:
        k = by_k[r["generator"], r["refiner"]]
        cells.append([r["generator"], r["refiner"], _f(100 * k["success"][0], 1),
                      _f(100 * k["gap_median"][0], 3), _f(100 * k["gap_mean"][0], 3),
                      _f(100 * r["best_of_k"], 1), _f(100 * k["gap_mean"][-1], 3),
                      _f(100 * r["gap_mean"], 3), _f(100 * r["at_best"], 1),
                      _f(r["optima_per_instance"], 2)])
    return cells


def table3b(rows: list[dict[str, Any]], baseline: str | None) -> Table:
    """Table 3b's (title, header, cells) from :func:`bench.reporting.best_of_k.curves`, in
    ``rows``' order: a column per K of :func:`~bench.reporting.best_of_k.table_ks`."""
    ks = table_ks(max(len(r["k"]) for r in rows))
    cells = []
    for r in rows:
        cells.append([r["generator"], r["refiner"], *(
            f"{_f(100 * r['success'][k - 1], 1)} / {_f(100 * r['gap_mean'][k - 1], 2)} / "
            f"{_f(r['wall_median'][k - 1], 3)}" if k <= len(r["k"]) else "-" for k in ks)])
        if baseline is not None:
            at = r["matches_baseline_at"]
            cells[-1].append("-" if r["baseline"] is None else
                             f"K = {at}" if at is not None else f"not within K = {len(r['k'])}")
    header = ["generator", "refiner", *(f"K = {k}" for k in ks)]
    if baseline is not None:
        header.append(f"reaches {baseline} at")
    return TABLE3B_TITLE.format(baseline=baseline or "the baseline"), header, cells


def markdown_table(title: str, header: list[str], cells: list[list[str]]) -> str:
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |",
             "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in cells]
    return "\n".join(lines) + "\n"


Table = tuple[str, list[str], list[list[str]]]  # (title, header, cells)


def all_tables(rows: Rows, generators: list[str], refiners: list[str], tol: float,
               time_limits: Mapping[str, float] | None = None,
               curves: list[dict[str, Any]] | None = None,
               roles: best_of_k.Roles | None = None) -> list[Table]:
    """(title, header, cells) of every table of a run; ``time_limits`` as in :func:`table2`;
    ``curves``: :func:`bench.reporting.best_of_k.run_curves` of the rows, if computed;
    ``roles``: the run's ranked and baseline generators
    (:func:`bench.reporting.best_of_k.recorded_roles`; None: as the plugins declare them)."""
    roles = roles if roles is not None else best_of_k.registered_roles(generators)
    t1 = table1(rows, generators, tol)
    t2 = table2(rows, generators, refiners, time_limits)
    out = [(TABLE1_TITLE.format(tol=tol), TABLE1_HEADER, table1_cells(t1))]
    families, by_family = table1_families(rows, [r["generator"] for r in t1], tol)
    if by_family:
        out.append((TABLE1B_TITLE.format(tol=tol), ["generator", *families],
                    table1_family_cells(families, by_family)))
    if t2:
        out.append((TABLE2_TITLE.format(tol=tol, shift=TIME_SHIFT_S), TABLE2_HEADER,
                    table2_cells(t2)))
        ranked = [(r["generator"], r["refiner"]) for r in t2]
        by_v = {(r["generator"], r["refiner"]): r
                for r in table2_by_violation(rows, generators, refiners, tol)}
        out.append((TABLE2B_TITLE, table2b_header(tol),
                    table2b_cells([by_v[key] for key in ranked])))
        failures = {(r["generator"], r["refiner"]): r
                    for r in table2_failures(rows, generators, refiners)}
        out.append(table2c([failures[key] for key in ranked], tol))
        if curves is None:
            curves = best_of_k.run_curves(rows, generators, refiners, roles)
        by_k = {(r["generator"], r["refiner"]): r for r in curves}
        out.append((TABLE3_TITLE, TABLE3_HEADER, table3_cells(t2, by_k)))
        out.append(table3b([by_k[key] for key in ranked], roles[1]))
    return out


def render_markdown(tables: list[Table]) -> str:
    return "\n".join(markdown_table(*t) for t in tables)


def _columns(header: list[str], *names: str) -> tuple[str, ...]:
    missing = [name for name in names if name not in header]
    if missing:  # a column renamed above and not here: fail at import, not in a user's run
        raise AssertionError(f"compact view names columns the table lacks: {missing}")
    return names


# `bench run`'s compact view, for a terminal narrower than a table: the columns that decide
# it, by the table's title up to its colon, most deciding first (a terminal too narrow even
# for these drops them from the end). None (or a table not named): every column, which are
# the table's data there (one per constraint family, range of V or solver status), so its
# headers wrap first and columns go from the right only where that is not enough. Only the
# terminal sees this: tables.md, the leaderboards and the HTML report keep every column.
COMPACT_COLUMNS: dict[str, tuple[str, ...] | None] = {
    "Table 1": _columns(TABLE1_HEADER, "generator", "feasible (per mille)", "V 25% quantile",
                        "rank", "feasible 95% CI (problems)", "V mean +- std"),
    "Table 1b": None,
    # ranked by success, then median time; "x best" compares a pair's times with the best's
    "Table 2": _columns(TABLE2_HEADER, "generator", "refiner", "success %", "time median",
                        "rank", "success 95% CI (problems)", "shifted geo. mean time: x best (s)",
                        "median sampling + solve",
                        "shifted geo. mean sampling + solve: x best (s)"),
    "Table 2b": None,
    "Table 2c": None,
    "Table 3": _columns(TABLE3_HEADER, "generator", "refiner", "first sample: success %",
                        "first sample: gap median %", "first sample: gap mean %",
                        "best of K: gap mean %", "local optima per problem"),
    "Table 3b": None,
}


def compact_table(table: Table, count: int | None = None) -> Table:
    """``table`` with only its deciding columns (:data:`COMPACT_COLUMNS`; the first ``count``
    of them if given), in the table's order."""
    title, header, cells = table
    keep = COMPACT_COLUMNS.get(title.split(":", 1)[0]) or tuple(header)
    index = [i for i, name in enumerate(header) if name in keep[:count]]
    return title, [header[i] for i in index], [[row[i] for i in index] for row in cells]
