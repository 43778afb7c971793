"""Refinement success of a finished `bench run` against each start's violation in one
constraint family, read from the run's rows (nothing is solved again).

    python examples/success_by_start_violation.py results/solvers-tabletop [--family obstacles]
        [--refiner ipopt] [--edges 0.001 1 5]

For each generator it bins the rows by the start's V in that family (the ``v_before:FAMILY``
column that Table 1b sums) and prints how many starts fall in each bin and how often the
refiner succeeded from them. It is how the tabletop leaderboard's "learned starts succeed less
often than uniform ones" was traced (docs/measurements/leaderboards.md#findings): learned starts
that pass through an obstacle end at IPOPT's points of local infeasibility about half the
time, while those that clear every obstacle converge.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder (holds results.parquet)")
    parser.add_argument("--family", default="obstacles")
    parser.add_argument("--refiner", default="ipopt")
    parser.add_argument("--edges", type=float, nargs="+", default=[1e-3, 1.0, 5.0],
                        help="inner bin edges of the start's family V (default 0.001 1 5)")
    args = parser.parse_args()
    path = args.run / "results.parquet"
    if not path.is_file():
        _fail(f"{path} not found: give a finished run's folder (bench run ... "
                 f"writes results/RUN_ID/results.parquet)")
    column = f"v_before:{args.family}"
    schema = pq.read_schema(path)
    if column not in schema.names:
        families = [n.removeprefix("v_before:") for n in schema.names
                    if n.startswith("v_before:")]
        _fail(f"no family '{args.family}' in this run; it has {families}")
    table = pq.read_table(path, columns=["generator", "refiner", "success", column])
    rows = table.filter(pc.equal(table["refiner"], args.refiner))
    if rows.num_rows == 0:
        _fail(f"no rows refined by '{args.refiner}' in this run")
    generator = np.array(rows["generator"].to_pylist())
    success = np.array(rows["success"].to_pylist(), bool)
    v = np.array(rows[column].to_pylist(), float)
    edges = [0.0, *sorted(args.edges), np.inf]
    labels = [f"[{lo:g}, {hi:g})" for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    print(f"{args.refiner} success by the start's {args.family} V ({args.run.name}); "
          f"cells: starts, success %")
    print("| generator | " + " | ".join(labels) + " | all |")
    print("|---" * (len(labels) + 2) + "|")
    for name in dict.fromkeys(generator):
        mine = generator == name
        cells = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            inside = mine & (v >= lo) & (v < hi)
            count = int(inside.sum())
            cells.append(f"{count}, {100 * success[inside].mean():.1f}%" if count else "0")
        cells.append(f"{int(mine.sum())}, {100 * success[mine].mean():.1f}%")
        print(f"| {name} | " + " | ".join(cells) + " |")


def _fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


if __name__ == "__main__":
    main()
