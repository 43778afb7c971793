"""Datasets whose shards are not all their own (issue 42), through the real CLI.

Each shard records the fingerprint of the spec it was solved for and the problems it holds
(:mod:`bench.shards`). Every reader checks them: a shard from another dataset, one
outside the metadata's problems, two that overlap, or one whose rows are not the problems it
records is one line and exit 2 on ``bench data info``, ``bench train`` and the ``knn``
generator, and on ``bench data --resume`` a warning, the shard set aside and its problems
solved again, the other shards' finished work kept. Two real tiny datasets (tabletop, horizon
10, 4 problems x 2 starts in shards of 2, seeds 0 and 1) are made once; each test damages a
copy.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from bench.dataset import METADATA, load_dataset, read_rows
from bench.errors import BenchError
from bench.registry import create_problem
from tests.conftest import run_bench
from tests.test_bad_input import one_line_error, succeeded

DATA = ("data", "--problem", "tabletop", "--set", "horizon=10", "--problems", "4", "--starts",
        "2", "--problems-per-shard", "2", "--workers", "1")
FIRST, SECOND = "shard-000000-000002.parquet", "shard-000002-000004.parquet"


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """The two real datasets, by seed."""
    root = tmp_path_factory.mktemp("datasets")
    for seed in (0, 1):
        succeeded(run_bench(*DATA, "--seed", str(seed), "--out", str(root / f"seed{seed}")))
    return {0: root / "seed0", 1: root / "seed1"}


def _copy(source: Path, tmp_path: Path) -> Path:
    out = tmp_path / "ds"
    shutil.copytree(source, out)
    return out


def _rows(path: Path) -> dict[str, list]:
    table = read_rows(path)
    return {c: table[c].to_pylist() for c in ("problem_index", "start", "status", "x", "y")}


def _info(path: Path) -> dict:
    result = run_bench("data", "info", str(path), "--json")
    succeeded(result)
    return json.loads(result.stdout)


def _knn(path: Path) -> list[str]:
    """``bench sample`` of the knn generator on dataset ``path``."""
    return ["sample", "--problem", "tabletop", "--set", "horizon=10", "--generator", "knn",
            "--generator-set", f"data={path}", "--problems", "1", "--per-problem", "1"]


def _resume(path: Path, *extra: str) -> str:
    """``bench data --resume`` with the dataset's own settings; its stderr."""
    return succeeded(run_bench(*DATA, "--out", str(path), "--resume", *extra,
                               env={"COLUMNS": "400"}))


def test_a_foreign_shard_beside_the_real_ones_is_refused_by_every_reader(made, tmp_path):
    """Seed 1's shard beside seed 0's: info counted 16/8 solves as complete, and train and
    knn used its solutions, without a word."""
    ds = _copy(made[0], tmp_path)
    foreign = ds / "shard-000000-000002-seed1.parquet"
    shutil.copyfile(made[1] / FIRST, foreign)
    line = one_line_error(run_bench("data", "info", str(ds)))
    assert foreign.name in line and "another dataset" in line and "seed 1" in line, line
    line = one_line_error(run_bench("train", "--problem", "tabletop", "--generator", "ddpm",
                                    "--data", str(ds), "--epochs", "1",
                                    "--out", str(tmp_path / "t")))
    assert foreign.name in line and "another dataset" in line, line
    assert not (tmp_path / "t").exists()
    line = one_line_error(run_bench(*_knn(ds)))
    assert foreign.name in line and "another dataset" in line, line
    # --resume sets it aside (kept, out of the dataset) and keeps the real shards' work
    stderr = _resume(ds)
    assert f"warning: shard {foreign}" in stderr and "nothing left to solve" in stderr, stderr
    assert not foreign.exists() and foreign.with_name(foreign.name + ".rejected").exists()
    assert _rows(ds) == _rows(made[0])


def test_resume_solves_a_shard_swapped_for_another_seeds_again(made, tmp_path):
    """Seed 1's shard of the same problems in place of seed 0's: --resume took it as finished
    ("nothing left to solve") and the statuses changed without a word."""
    ds = _copy(made[0], tmp_path)
    shutil.copyfile(made[1] / SECOND, ds / SECOND)
    line = one_line_error(run_bench("data", "info", str(ds)))
    assert SECOND in line and "another dataset" in line, line
    stderr = _resume(ds)
    assert f"warning: shard {ds / SECOND}" in stderr and "seed 1" in stderr, stderr
    assert "nothing left to solve" not in stderr
    assert _rows(ds) == _rows(made[0])
    assert _info(ds)["status_counts"] == _info(made[0])["status_counts"]
    assert (ds / (SECOND + ".rejected")).exists()


def test_metadata_claiming_fewer_problems_than_the_shards_hold_is_refused(made, tmp_path):
    """metadata.json edited to 2 problems over 4 problems' shards: info said "4/2 problems"."""
    ds = _copy(made[0], tmp_path)
    meta = json.loads((ds / METADATA).read_text())
    meta["spec"]["problems"] = 2
    (ds / METADATA).write_text(json.dumps(meta))
    line = one_line_error(run_bench("data", "info", str(ds)))
    assert SECOND in line and "problems 2-3" in line and "2 problems" in line, line
    with pytest.raises(BenchError, match=SECOND):
        load_dataset(ds, create_problem("tabletop", {"horizon": 10}))
    # resumed as the metadata now says (2 problems): the shard beyond them is set aside
    stderr = _resume(ds, "--problems", "2")
    assert f"warning: shard {ds / SECOND}" in stderr, stderr
    assert _info(ds)["rows"] == 4 and _info(ds)["complete"] is True


def test_overlapping_shards_are_refused(made, tmp_path):
    """A copy of a shard beside it (a file manager's "(1)") holds its problems twice."""
    ds = _copy(made[0], tmp_path)
    copy = ds / "shard-000000-000002 (1).parquet"
    shutil.copyfile(ds / FIRST, copy)
    line = one_line_error(run_bench("data", "info", str(ds)))
    assert FIRST in line and copy.name in line and "overlap" in line, line
    with pytest.raises(BenchError, match="overlap"):
        load_dataset(ds)
    stderr = _resume(ds)
    assert f"warning: shard {copy}" in stderr, stderr
    assert _rows(ds) == _rows(made[0])


def test_a_shard_whose_rows_are_not_the_problems_it_records_is_refused(made, tmp_path):
    """The second shard's rows relabelled as problems 0-1 (its record says 2-3)."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    ds = _copy(made[0], tmp_path)
    table = pq.read_table(ds / SECOND)
    column = table.schema.get_field_index("problem_index")
    table = table.set_column(column, "problem_index",
                             pc.subtract(table["problem_index"], pa.scalar(2, pa.int64())))
    pq.write_table(table, ds / SECOND)
    line = one_line_error(run_bench("data", "info", str(ds)))
    assert SECOND in line and "problems 2-3" in line and "0-1" in line, line
    stderr = _resume(ds)
    assert f"warning: shard {ds / SECOND}" in stderr, stderr
    assert _rows(ds) == _rows(made[0])


def test_a_dataset_from_before_fingerprints_loads_with_a_warning(made, tmp_path, capsys):
    """Shards written before they carried a fingerprint are taken on the metadata's word (their
    problems still checked from their rows), with one warning."""
    import pyarrow.parquet as pq

    ds = _copy(made[0], tmp_path)
    for shard in ds.glob("shard-*.parquet"):
        pq.write_table(pq.read_table(shard).replace_schema_metadata(None), shard)
    result = run_bench("data", "info", str(ds), "--json")
    stderr = succeeded(result)
    assert len(stderr.splitlines()) == 1 and "fingerprint" in stderr, stderr
    assert json.loads(result.stdout)["rows"] == 8
    dataset = load_dataset(ds, create_problem("tabletop", {"horizon": 10}))
    assert len(dataset.x) == _info(made[0])["kept"]
    assert "fingerprint" in capsys.readouterr().err
    # an old shard outside the metadata's problems is still refused
    meta = json.loads((ds / METADATA).read_text())
    meta["spec"]["problems"] = 2
    (ds / METADATA).write_text(json.dumps(meta))
    assert SECOND in one_line_error(run_bench("data", "info", str(ds)))


def test_an_incomplete_dataset_is_used_with_a_warning(made, tmp_path):
    """A dataset with a shard missing trains and answers knn on what is there, saying so."""
    ds = _copy(made[0], tmp_path)
    (ds / SECOND).unlink()
    result = run_bench(*_knn(ds))
    stderr = succeeded(result)
    assert "incomplete" in stderr and "problems 2-3" in stderr, stderr
    assert _info(ds)["complete"] is False  # from the files, whatever metadata.json says


def test_the_page_lists_every_field_of_a_shards_record() -> None:
    from bench.shards import ShardRecord
    from tests.test_docs_run_folder import _compare, _table

    _compare(set(_table("### Shard metadata")), set(ShardRecord.model_fields),
             "a shard's trajbench.shard record")
