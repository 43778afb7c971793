"""Does retrieval over the symmetry orbit of the dataset help ``knn``? (``knn.orbit``)

Scores ``knn`` with and without ``orbit`` on fixed problems of the *validation* stream (the
stream the recipe ablation scores on, disjoint from training and test problems), the same
candidates per problem for both: V mean, V 25% quantile, feasible per mille and the share of
samples whose goal constraints hold, and the paired difference over problems (orbit minus
plain, 95% t-interval of the per-problem means).

    python benchmarks/knn_orbit.py --problem tabletop --data data/tabletop-seed0
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def figures(problem, x: np.ndarray, y: np.ndarray, per_problem: int) -> dict[str, np.ndarray]:
    """Per-sample V, feasibility and goal, each reshaped to (problems, per_problem)."""
    flat_x, flat_y = x.reshape(-1, problem.n), np.repeat(y, per_problem, axis=0)
    v = np.asarray(problem.violation(flat_x, flat_y), float)
    tol = problem.settings.feasibility_tol
    groups = problem.violation_by_family(flat_x, flat_y)
    goal = np.all([g < tol for name, g in groups.items() if "goal" in name], axis=0)
    shape = (len(y), per_problem)
    return {"v": v.reshape(shape), "feasible": (v < tol).reshape(shape),
            "goal": np.asarray(goal).reshape(shape)}


def paired(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """Mean of b - a over problems and its 95% t-interval (normal quantile past 30 problems)."""
    from scipy import stats

    d = b.mean(axis=1) - a.mean(axis=1)
    half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / math.sqrt(len(d))
    return float(d.mean()), float(d.mean() - half), float(d.mean() + half)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", required=True)
    parser.add_argument("--data", required=True, help="a `bench data` dataset of the problem")
    parser.add_argument("--problems", type=int, default=200, help="validation problems")
    parser.add_argument("--per-problem", type=int, default=10)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()

    from bench import seeds
    from bench.registry import create_problem, plugin_class
    from bench.symmetry import group
    from generators.diffusion.evaluation import VALIDATION_STREAM

    problem = create_problem(args.problem)
    y = seeds.params(problem, VALIDATION_STREAM, 0, range(args.problems))
    print(f"{problem.name}: {args.problems} validation problems x {args.per_problem}, "
          f"symmetry group of {len(group(problem))}")
    got = {}
    for orbit in (False, True):
        knn = plugin_class("generator", "knn")({"data": args.data, "orbit": orbit})
        got[orbit] = figures(problem, knn.sample(problem, y, args.per_problem, seed=0), y,
                             args.per_problem)
    results: dict[str, dict[str, float]] = {}
    for orbit, f in got.items():
        name = "orbit" if orbit else "plain"
        results[name] = {"v_mean": float(f["v"].mean()),
                         "v_q25": float(np.quantile(f["v"], 0.25)),
                         "feasible_permille": 1e3 * float(f["feasible"].mean()),
                         "goal_percent": 100 * float(f["goal"].mean())}
        print(f"  {name:6s} " + "  ".join(f"{k} {v:.3f}" for k, v in results[name].items()))
    for key, scale in (("v", 1.0), ("feasible", 1e3), ("goal", 100.0)):
        mean, low, high = (scale * value for value in paired(
            got[False][key].astype(float), got[True][key].astype(float)))
        results[f"orbit minus plain: {key}"] = {"mean": mean, "low": low, "high": high}
        print(f"  orbit minus plain, {key}: {mean:+.3f} [{low:+.3f}, {high:+.3f}]")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
