"""A dataset's shards: each says which dataset it was solved for and which problems it holds,
and every reader checks both.

A shard ``shard-FIRST-LAST.parquet`` holds every start of problems FIRST to LAST-1. Its parquet
key-value metadata ``trajbench.shard`` is a :class:`ShardRecord`: the fingerprint of the spec it
was solved for (with that spec) and its FIRST and LAST. A shard is this dataset's when it
was solved for the spec in ``metadata.json`` (every field but ``problems``, which says how far
the dataset reaches, not what a row holds), its rows are every start of exactly the problems
it records, those lie inside the metadata's problems, no other shard holds any of them, and it
is one of the dataset's shards (its range one of :func:`shard_ranges`, its name that range's).
A reader (``bench data info``, :func:`bench.dataset.load_dataset`, so ``bench train`` and
any generator that reads a dataset) refuses any other with one error naming the file;
``bench data --resume`` sets it aside (renamed ``NAME.rejected``) with a warning and solves
what is then missing.

Shards written before the record carry none: they are taken on the metadata's word, the
problems they hold read from their rows and checked as above, with one warning.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from bench.columns import fixed_size_list
from bench.errors import BenchError
from bench.settings import error_line

ROW_KEYS = ("problem_index", "start", "y", "x", "status", "success", "kept", "objective",
            "violation", "solve_time_s", "iterations")
# Columns a shard written since has (read when there; an older shard reads them as empty):
# ``message``, why a solve failed (the refiner's status text, or that the instance's
# parameters were not finite)
OPTIONAL_KEYS = ("message",)
RECORD_KEY = b"trajbench.shard"
PATTERN = "shard-*.parquet"
REJECTED = ".rejected"  # the suffix of a shard --resume set aside: no longer matches PATTERN
METADATA = "metadata.json"


class ShardRecord(BaseModel):
    """The ``trajbench.shard`` record in a shard's parquet metadata."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    fingerprint: str = Field(description="fingerprint(spec): what the rows were solved for")
    first: int = Field(ge=0, description="the first problem the shard holds")
    last: int = Field(ge=1, description="one past the last problem it holds")
    spec: dict[str, Any] = Field(description="the spec it was solved for, as metadata.json "
                                 "holds it, so a refusal can say what differs")


@dataclass(frozen=True)
class Shard:
    """One checked shard file: the problems first..last-1, ``recorded`` False for a shard
    written before shards carried a :class:`ShardRecord`."""

    file: Path
    first: int
    last: int
    recorded: bool


class _NotThisDatasets(Exception):
    """Why a readable shard is not one of this dataset's (its text follows "shard FILE")."""


def warn_on_stderr(message: str) -> None:
    sys.stderr.write(f"warning: {message}\n")


def shard_name(first: int, last: int) -> str:
    return f"shard-{first:06d}-{last:06d}.parquet"


def shard_ranges(spec: Any) -> list[tuple[int, int]]:
    step = spec.problems_per_shard
    return [(i, min(i + step, spec.problems)) for i in range(0, spec.problems, step)]


def fingerprint(spec: Any) -> str:
    """A hash of every field of ``spec`` (a GenerationSpec) but ``problems``: two shards of
    equal fingerprint hold the same rows for the same problem."""
    fields = spec.model_dump(mode="json", exclude={"problems"})
    text = json.dumps(fields, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def to_table(columns: dict[str, np.ndarray], spec: Any, first: int, last: int) -> Any:
    """Shard ``first..last-1``'s rows as a pyarrow table that records ``spec``."""
    import pyarrow as pa

    table = pa.table({key: fixed_size_list(value, value.shape[1]) if value.ndim == 2
                      else pa.array(value) for key, value in columns.items()})
    record = ShardRecord(fingerprint=fingerprint(spec), first=first, last=last,
                         spec=spec.model_dump(mode="json"))
    return table.replace_schema_metadata({RECORD_KEY: record.model_dump_json().encode()})


def _problems(first: int, last: int) -> str:
    return f"problem {first}" if last - first == 1 else f"problems {first}-{last - 1}"


def damage(file: Path) -> str:
    """Why ``file`` does not read back as a shard ("" if it does): unreadable, or columns
    missing."""
    import pyarrow.parquet as pq

    try:
        names = set(pq.read_schema(file).names)
    except Exception as err:  # pyarrow raises several kinds on a damaged file
        return error_line(err)
    missing = [key for key in ROW_KEYS if key not in names]
    return f"columns {', '.join(missing)} missing" if missing else ""


def _foreign(record: ShardRecord, spec: Any) -> str:
    """What differs between the spec a shard records and ``spec`` ("" if nothing but
    ``problems``: its fingerprint predates a field added to the spec since)."""
    try:
        theirs = type(spec).model_validate(record.spec).model_dump(mode="json")
    except ValidationError:
        theirs = None
    if theirs is not None:
        ours = spec.model_dump(mode="json")
        differ = []
        for key in sorted(ours.keys() - {"problems"}):
            a, b = theirs.get(key), ours.get(key)
            if isinstance(a, dict) and isinstance(b, dict):
                differ += [f"{key}.{name} {a.get(name)!r}, this dataset's {b.get(name)!r}"
                           for name in sorted(a.keys() | b.keys()) if a.get(name) != b.get(name)]
            elif a != b:
                differ.append(f"{key} {a!r}, this dataset's {b!r}")
        if not differ:
            return ""
    else:
        differ = ["its recorded spec is not a dataset spec"]
    return (f"was made for another dataset ({'; '.join(differ)}; fingerprint "
            f"{record.fingerprint}, this dataset's {fingerprint(spec)})")


def _inspect(file: Path, table: Any, spec: Any) -> Shard:
    """The shard ``file`` (its ``table`` holds at least problem_index and start), checked on
    its own against ``spec``; raises :class:`_NotThisDatasets`."""
    raw = (table.schema.metadata or {}).get(RECORD_KEY)
    index = table["problem_index"].to_numpy()
    start = table["start"].to_numpy()
    if raw is not None:
        try:
            record = ShardRecord.model_validate_json(raw)
        except ValidationError as err:
            raise _NotThisDatasets(f"has a corrupt trajbench.shard record ({error_line(err)})"
                                   ) from None
        if record.fingerprint != fingerprint(spec) and (why := _foreign(record, spec)):
            raise _NotThisDatasets(why)
        first, last = record.first, record.last
    elif len(index) == 0:
        raise _NotThisDatasets("holds no rows")
    else:
        first, last = int(index.min()), int(index.max()) + 1
    problems = np.arange(first, last)
    expected = (np.repeat(problems, spec.starts), np.tile(np.arange(spec.starts), len(problems)))
    if not (np.array_equal(index, expected[0]) and np.array_equal(start, expected[1])):
        held = sorted(set(index.tolist()))
        what = (f"{len(index)} rows, not {len(expected[0])} ({spec.starts} starts of each)"
                if held == problems.tolist() else
                "no rows" if not held else
                f"rows of {_problems(held[0], held[-1] + 1)}"
                + ("" if len(held) == held[-1] - held[0] + 1 else " with gaps"))
        raise _NotThisDatasets(f"records {_problems(first, last)} but holds {what}")
    if last > spec.problems:
        raise _NotThisDatasets(f"holds {_problems(first, last)}, outside the dataset's "
                               f"{spec.problems} problems in {METADATA}")
    return Shard(file, first, last, raw is not None)


def _layout(shard: Shard, spec: Any) -> None:
    """Raises :class:`_NotThisDatasets` where ``shard`` is not one of the dataset's shards."""
    name = shard_name(shard.first, shard.last)
    if (shard.first, shard.last) not in shard_ranges(spec):
        raise _NotThisDatasets(f"holds {_problems(shard.first, shard.last)}, not one of this "
                               f"dataset's shards ({spec.problems_per_shard} problems each)")
    if shard.file.name != name:
        raise _NotThisDatasets(f"holds {_problems(shard.first, shard.last)}, so its name "
                               f"should be {name}")


@dataclass
class Contents:
    """Every row of a dataset's shards, sorted by (problem_index, start), and the shards."""

    table: Any
    shards: list[Shard]

    def missing(self, spec: Any) -> list[tuple[int, int]]:
        """The dataset's shard ranges no shard holds."""
        held = {(s.first, s.last) for s in self.shards}
        return [r for r in shard_ranges(spec) if r not in held]

    def notes(self, path: Path, spec: Any, incomplete: bool) -> list[str]:
        """The warnings a reader gives: shards taken on the metadata's word, and (with
        ``incomplete``) problems no shard holds."""
        out = []
        old = [s for s in self.shards if not s.recorded]
        if old:
            out.append(f"{path}: {len(old)} of its {len(self.shards)} shards predate the "
                       "record of their dataset's fingerprint: taken on the word of its "
                       f"{METADATA} (only the problems they hold are checked)")
        missing = self.missing(spec)
        if incomplete and missing:
            merged: list[list[int]] = []  # adjacent ranges as one: "problems 24-499"
            for first, last in missing:
                if merged and merged[-1][1] == first:
                    merged[-1][1] = last
                else:
                    merged.append([first, last])
            gaps = ", ".join(_problems(first, last) for first, last in merged)
            there = sum(s.last - s.first for s in self.shards)
            out.append(f"{path} is incomplete: no shard holds {gaps}; using the {there} of "
                       f"its {spec.problems} problems that are there (bench data --resume "
                       "with its settings solves the rest)")
        return out


def read(path: Path, spec: Any) -> Contents:
    """Every shard of the dataset in ``path`` whose metadata holds ``spec``, each checked;
    one :class:`BenchError` naming the first shard that is not the dataset's."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables, shards = [], []
    for file in sorted(path.glob(PATTERN)):
        reason = damage(file)
        if not reason:
            try:
                present = set(pq.read_schema(file).names)
                table = pq.read_table(file, columns=list(ROW_KEYS) + [
                    key for key in OPTIONAL_KEYS if key in present])
                table = _with_optional(table)
            except Exception as err:  # pyarrow raises several kinds on a damaged file
                reason = error_line(err)
        if reason:
            raise BenchError(f"shard {file} is corrupt: {reason}")
        try:
            shards.append(_inspect(file, table, spec))
        except _NotThisDatasets as why:
            raise BenchError(f"shard {file} {why}") from None
        tables.append(table.replace_schema_metadata(None))
    if not tables:
        raise BenchError(f"{path} has no shards yet")
    reach: Shard | None = None  # of the shards so far, the one reaching furthest
    for shard in sorted(shards, key=lambda s: (s.first, s.file.name)):
        if reach is not None and shard.first < reach.last:
            raise BenchError(f"shards {reach.file} and {shard.file.name} overlap: both hold "
                             f"{_problems(shard.first, min(shard.last, reach.last))}")
        if reach is None or shard.last > reach.last:
            reach = shard
    for shard in shards:
        try:
            _layout(shard, spec)
        except _NotThisDatasets as why:
            raise BenchError(f"shard {shard.file} {why}") from None
    try:
        table = pa.concat_tables(tables)
    except pa.ArrowInvalid as err:  # shards whose columns do not agree (one edited)
        raise BenchError(f"{path}: shards disagree on their columns: "
                         f"{str(err).splitlines()[0]}") from None
    return Contents(table.sort_by([("problem_index", "ascending"), ("start", "ascending")]),
                    shards)


def _with_optional(table: Any) -> Any:
    """``table`` with every :data:`OPTIONAL_KEYS` column (empty strings where an older shard
    has none), in one order, so shards of both ages concatenate."""
    import pyarrow as pa

    for key in OPTIONAL_KEYS:
        if key not in table.column_names:
            table = table.append_column(key, pa.array([""] * table.num_rows, pa.string()))
    return table.select(list(ROW_KEYS) + list(OPTIONAL_KEYS))


def set_aside_for_resume(out: Path, spec: Any, warn: Callable[[str], None]) -> None:
    """Before a resume: a shard that does not read back whole (damaged after it was written)
    is removed, one that reads but is not this dataset's is renamed ``NAME.rejected``, each
    with a warning; the resume then solves whatever is missing. What is left is only the
    dataset's own shards (so none overlap)."""
    import pyarrow.parquet as pq

    for file in sorted(out.glob(PATTERN)):
        reason = damage(file)
        if not reason:
            try:
                table = pq.read_table(file, columns=["problem_index", "start"])
            except Exception as err:  # pyarrow raises several kinds on a damaged file
                reason = error_line(err)
        if reason:
            warn(f"shard {file} is unreadable ({reason}); solving it again")
            file.unlink()
            continue
        try:
            _layout(_inspect(file, table, spec), spec)
        except _NotThisDatasets as why:
            aside = file.with_name(file.name + REJECTED)
            warn(f"shard {file} {why}; set aside as {aside.name}")
            os.replace(file, aside)
