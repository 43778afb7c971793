"""docs/reference/run-folder.md against the code: the page's tables of columns and fields must
name exactly what the code writes, so a column or a manifest field added, renamed or dropped
fails here until the page says so too.

The row schema is the run's own columns and ``bench.refiner.RefineResult``'s fields:
``bench.running.store.part_table`` builds every row of a run (parts and the merged
``results.parquet`` alike). It is called here on two
made-up failure rows of one two-car instance (no solve), and its table is compared with the
page's, names and arrow types. The manifest's and the dataset's fields come from their
pydantic models, the dataset's columns from ``bench.shards.ROW_KEYS``. The page's Python
recipes are run against a run folder holding that table.
"""

from __future__ import annotations

import importlib.util
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

PAGE = Path(__file__).resolve().parents[1] / "docs" / "reference" / "run-folder.md"
FAMILY = "v_before:FAMILY"  # how the page names the per-family columns
RUN_ID = "20261223-135550-twocar"
BUILTIN_PACKAGES = {"problems", "generators", "refiners"}


def _section(heading: str) -> str:
    """The page's text under the line ``heading`` up to the next heading (code blocks are
    not headings)."""
    lines = PAGE.read_text(encoding="utf-8").splitlines()
    assert heading in lines, f"{PAGE.name} has no heading {heading!r}"
    out, in_code = [], False
    for line in lines[lines.index(heading) + 1:]:
        if line.startswith("```"):
            in_code = not in_code
        elif line.startswith("#") and not in_code:
            break
        out.append(line)
    return "\n".join(out)


def _table(heading: str) -> dict[str, list[str]]:
    """The rows of the tables under ``heading`` whose first cell is one `name`: name -> the
    other cells."""
    rows: dict[str, list[str]] = {}
    for line in _section(heading).splitlines():
        if not line.startswith("|"):
            continue
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        name = re.fullmatch(r"`([^`]+)`", cells[0])
        if name:
            assert name[1] not in rows, f"{heading}: {name[1]} listed twice"
            rows[name[1]] = cells[1:]
    assert rows, f"{PAGE.name}: no table of names under {heading!r}"
    return rows


def _compare(documented: set[str], actual: set[str], what: str) -> None:
    missing, extra = sorted(actual - documented), sorted(documented - actual)
    assert not missing and not extra, (
        f"{PAGE.name} and the code disagree on {what}: not on the page {missing}, "
        f"on the page but not in the code {extra}")


@pytest.fixture(scope="module")
def part() -> tuple[Any, Any]:
    """(problem, the part table of two made-up rows): sample 0 a failure from a finite
    candidate, sample 1 from a NaN one (a generator's failure)."""
    from bench import seeds
    from bench.refiner import failure_row
    from bench.registry import create_problem
    from bench.running import store

    problem = create_problem("twocar", {})
    y = seeds.held_out_params(problem, 0, 1)[0]
    lower, upper = problem.bounds()
    candidates = np.stack([np.random.default_rng(0).uniform(lower, upper),
                           np.full(problem.n, np.nan)])
    rows = []
    for sample, x0 in enumerate(candidates):
        row = failure_row("error", "made up for the test", x0, 0.0)
        row.update(sample=sample, row_seed=sample)
        rows.append(row)
    table = store.part_table(RUN_ID, problem, (0, "uniform", "ipopt", 0), y, candidates,
                               rows, 0.25)
    return problem, table


def _documented_name(column: str) -> str:
    return FAMILY if column.startswith("v_before:") else column


def _type_name(arrow_type: Any, problem: Any) -> str:
    """An arrow type as the page writes it: vectors by their width's name, n or k."""
    import pyarrow as pa

    if pa.types.is_fixed_size_list(arrow_type):
        width = {problem.n: "n", problem.k: "k"}[arrow_type.list_size]
        return f"fixed_size_list<{arrow_type.value_type}>[{width}]"
    return str(arrow_type)


def test_the_page_lists_every_column_of_a_run_and_no_other(part: tuple[Any, Any]) -> None:
    _, table = part
    _compare(set(_table("## results.parquet")),
             {_documented_name(c) for c in table.column_names}, "the columns of a run's rows")


def test_the_page_gives_each_column_its_stored_type(part: tuple[Any, Any]) -> None:
    problem, table = part
    documented = _table("## results.parquet")
    wrong = []
    for field in table.schema:
        cells = documented.get(_documented_name(field.name))  # a missing one: the test above
        if cells is not None and cells[0] != _type_name(field.type, problem):
            wrong.append(f"{field.name}: page {cells[0]}, code {_type_name(field.type, problem)}")
    assert not wrong, wrong


def test_the_columns_parts_need_and_the_tables_read_are_marked_so() -> None:
    from bench.reporting import tables
    from bench.running import store

    documented = _table("## results.parquet")
    assert store.PART_COLUMNS <= set(documented)
    # the last cell says which tables read a column; exactly those Rows loads name a Table
    read = {name for name, cells in documented.items() if "Table" in cells[-1]}
    _compare(read, {*tables.COLUMNS, FAMILY}, "the columns the tables read")
    assert tables.FAMILY_PREFIX + "FAMILY" == FAMILY


def test_the_page_lists_the_family_columns_of_every_builtin_problem() -> None:
    from bench.registry import create_problem, names, plugin_class

    documented = _table("### Family columns")
    builtin = [name for name in names("problem")
               if plugin_class("problem", name).__module__.split(".")[0] in BUILTIN_PACKAGES]
    _compare(set(documented), set(builtin), "the built-in problems")
    for name in builtin:
        columns = [f"v_before:{family}"
                   for family in create_problem(name, {}).constraint_families()]
        assert documented[name][0] == ", ".join(f"`{c}`" for c in columns), name


def test_the_page_lists_every_field_of_the_manifest() -> None:
    from bench.running.config import Manifest, PluginRecord, RunConfig, RunSession

    _compare(set(_table("## manifest.json")), set(Manifest.model_fields), "manifest.json")
    _compare(set(_table("### config")), set(RunConfig.model_fields), "the manifest's config")
    _compare(set(_table("### sessions")), set(RunSession.model_fields),
             "the manifest's sessions")
    _compare(set(_table("### plugins")), set(PluginRecord.model_fields),
             "the manifest's plugin records")


def test_the_page_lists_every_field_and_column_of_a_dataset() -> None:
    from bench.dataset import DatasetMeta, GenerationSpec
    from bench.shards import ROW_KEYS

    _compare(set(_table("### metadata.json")), set(DatasetMeta.model_fields),
             "a dataset's metadata.json")
    _compare(set(_table("### spec")), set(GenerationSpec.model_fields), "a dataset's spec")
    _compare(set(_table("### Shard columns")), set(ROW_KEYS), "a dataset's shard columns")


def test_failures_and_non_finite_values_read_as_the_page_says(part: tuple[Any, Any]) -> None:
    """A call that never ran: error, no x (NaN), no objective (NaN), V after +inf, no time; a
    NaN candidate: V before +inf in every family too."""
    _, table = part
    rows = table.to_pylist()
    for row in rows:
        assert (row["status"], row["success"], row["solve_time_s"], row["iterations"]) == \
            ("error", False, 0.0, 0)
        assert math.isnan(row["objective"]) and row["v_after"] == math.inf
        assert all(math.isnan(v) for v in row["x"])
    assert math.isfinite(rows[0]["v_before"])
    nan_start = rows[1]
    assert all(math.isnan(v) for v in nan_start["x0"])
    assert nan_start["v_before"] == math.inf
    assert all(v == math.inf for k, v in nan_start.items() if k.startswith("v_before:"))
    assert set(_section("### Failures and non-finite values").split("|")) >= {
        " `error` ", " `time_limit` ", " NaN ", " +inf "}


def test_the_recipes_on_the_page_run(part: tuple[Any, Any], tmp_path: Path,
                                     monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    import pyarrow.parquet as pq

    _, table = part
    blocks = re.findall(r"```python\n(.*?)```", _section("## Reading the rows"), re.S)
    assert len(blocks) >= 2, "the page's recipes are gone"
    paths = {p for block in blocks for p in re.findall(r'"([^"]*results\.parquet)"', block)}
    assert paths == {f"results/{RUN_ID}/results.parquet"}, paths
    (tmp_path / "results" / RUN_ID).mkdir(parents=True)
    pq.write_table(table, tmp_path / "results" / RUN_ID / "results.parquet")
    monkeypatch.chdir(tmp_path)
    ran = 0
    for number, block in enumerate(blocks):
        modules = re.findall(r"^(?:from|import) (\w+)", block, re.M)
        if any(importlib.util.find_spec(module) is None for module in modules):
            continue  # pandas, which trajbench does not need
        exec(compile(block, f"{PAGE.name}, recipe {number}", "exec"), {"__name__": "recipe"})
        ran += 1
    assert ran >= 2 and capsys.readouterr().out.strip()
