"""Do a finished run's rows still stand for today's code? Re-solve a sample of them.

A leaderboard is derived from rows that an older commit solved. After a refiner changes, this
script re-solves a random sample of the run's rows of one refiner from their stored starts
(``x0``) with the code as it is now, and prints how many keep their status and success, the
largest difference in x and in the objective, and the ratio of today's solve times to the
stored ones (on the same machine only; a ratio, since machines differ from day to day).

    python benchmarks/reproduce_rows.py --run results/solvers-tabletop --refiner sqp --rows 300
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

X_MOVED = 1e-6  # a solution that moved by more (max abs, any entry) is counted


def reproduce(run: Path, refiner_name: str, rows: int, seed: int) -> dict[str, Any]:
    """Re-solve ``rows`` rows of ``refiner_name`` drawn at random (``seed``) from ``run``."""
    import pyarrow.parquet as pq

    from bench.registry import create_problem, plugin_class
    from bench.running.config import variant_base, variant_settings
    from bench.running.store import read_manifest

    manifest = read_manifest(run)
    config = manifest.config
    table = pq.read_table(run / "results.parquet")
    chosen = np.flatnonzero(np.asarray(table["refiner"].to_numpy(zero_copy_only=False))
                            == refiner_name)
    if chosen.size == 0:
        raise SystemExit(f"{run} has no rows of refiner '{refiner_name}'")
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(chosen, size=min(rows, chosen.size), replace=False))
    stored = table.take(chosen).to_pylist()
    problem = create_problem(config.problem, config.problem_settings)
    refiner = plugin_class("refiner", variant_base(refiner_name))(
        variant_settings(config.refiner_settings, refiner_name) or None)
    same_status = same_success = 0
    changes: dict[str, int] = {}
    x_diff, objective_diff, now_s, then_s, moved, both = 0.0, 0.0, [], [], 0, 0
    for row in stored:
        started = time.perf_counter()
        again = refiner.refine(problem, np.asarray(row["y"]), np.asarray(row["x0"]))
        now_s.append(time.perf_counter() - started)
        then_s.append(row["solve_time_s"])
        same_status += again.status == row["status"]
        if again.status != row["status"]:
            change = f"{row['status']} -> {again.status}"
            changes[change] = changes.get(change, 0) + 1
        same_success += bool(again.success) == bool(row["success"])
        if again.success and row["success"]:
            difference = float(np.max(np.abs(np.asarray(again.x) - np.asarray(row["x"]))))
            x_diff = max(x_diff, difference)
            moved += difference > X_MOVED
            both += 1
            objective_diff = max(objective_diff, abs(again.objective - row["objective"])
                                 / max(1.0, abs(row["objective"])))
    return {"run": str(run), "run_commit": manifest.git_commit, "refiner": refiner_name,
            "rows": len(stored), "same_status": same_status, "status_changes": changes,
            "same_success": same_success,
            "both_solved": both, "max_abs_x_difference_both_solved": x_diff,
            f"both_solved_x_differs_by_over_{X_MOVED:g}": moved,
            "max_relative_objective_difference_both_solved": objective_diff,
            "median_solve_s_now": float(np.median(now_s)),
            "median_solve_s_stored": float(np.median(then_s)),
            "median_time_ratio_now_over_stored": float(np.median(np.asarray(now_s)
                                                                 / np.asarray(then_s)))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a finished run's folder")
    parser.add_argument("--refiner", required=True, help="whose rows to solve again")
    parser.add_argument("--rows", type=int, default=300, help="how many, drawn at random")
    parser.add_argument("--seed", type=int, default=0, help="seed of the draw")
    args = parser.parse_args(argv)
    print(json.dumps(reproduce(args.run, args.refiner, args.rows, args.seed), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
