"""How close training solutions and model samples sit to each inequality family's bound.

A locally optimal trajectory sits on its active constraints, so a generative model that
reproduces its training data lands on either side of them. Printed per inequality family
(as ``bench describe`` lists them): for each dataset, the share of kept solutions where the
family's largest g(x) is within 1e-4 of 0 (active) and the quantiles of that largest g; for
each checkpoint, the same quantiles over its samples on problems of the *validation* stream and
the share of samples where the family holds (its V below the feasibility tolerance). Units are
the constraint's own (tabletop's goal: |p_N - g|^2 - 0.2^2, in m^2).

    python benchmarks/active_constraints.py --problem tabletop --data data/tabletop-seed0 \\
        --checkpoint runs/tabletop-ddpm-seed0/best.safetensors --problems 50
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)
ACTIVE = 1e-4


def largest_by_family(problem: Any, x: np.ndarray, y: np.ndarray) -> dict[str, np.ndarray]:
    """Each inequality family's largest g(x, y), per row: {family: (B,)}."""
    ineq = np.asarray(problem.inequalities(x, y), dtype=float)
    out: dict[str, list[np.ndarray]] = {}
    first = 0
    for group in problem.constraint_groups():
        if group.kind != "ineq":
            continue
        out.setdefault(group.family, []).append(ineq[:, first:first + group.count].max(axis=1))
        first += group.count
    return {family: np.max(parts, axis=0) for family, parts in out.items()}


def describe(values: np.ndarray) -> dict[str, float]:
    return {f"q{round(100 * q)}": float(np.quantile(values, q)) for q in QUANTILES}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", required=True)
    parser.add_argument("--data", nargs="*", default=[], help="bench data datasets")
    parser.add_argument("--checkpoint", nargs="*", default=[], help="diffusion checkpoints")
    parser.add_argument("--generator", default="ddpm", help="the generator that samples them")
    parser.add_argument("--problems", type=int, default=50, help="validation problems")
    parser.add_argument("--per-problem", type=int, default=10)
    parser.add_argument("--sampling", default="{}", help="JSON of sampling settings")
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()

    from bench import dataset as data
    from bench import seeds
    from bench.registry import create_problem, plugin_class
    from generators.diffusion.evaluation import VALIDATION_STREAM
    from generators.diffusion.settings import DiffusionSettings

    problem = create_problem(args.problem)
    report: dict[str, Any] = {"problem": args.problem, "datasets": {}, "checkpoints": {}}
    for path in args.data:
        dataset = data.load_dataset(Path(path), problem)
        largest = largest_by_family(problem, dataset.x, dataset.y)
        report["datasets"][path] = {
            family: {"active_share": float(np.mean(g >= -ACTIVE)), **describe(g)}
            for family, g in largest.items()}
    y = seeds.params(problem, VALIDATION_STREAM, 0, range(args.problems))
    flat_y = np.repeat(y, args.per_problem, axis=0)
    tol = problem.settings.feasibility_tol
    for path in args.checkpoint:
        generator = plugin_class("generator", args.generator)()
        generator.use_checkpoint(Path(path), problem)
        model = generator.model(problem)
        x = problem.clip(model.sample(y, args.per_problem,
                                      DiffusionSettings(**json.loads(args.sampling)), seed=0))
        flat_x = x.reshape(-1, problem.n)
        largest = largest_by_family(problem, flat_x, flat_y)
        by_family = problem.violation_by_family(flat_x, flat_y)
        report["checkpoints"][path] = {
            family: {"holds_share": float(np.mean(by_family[family] < tol)), **describe(g)}
            for family, g in largest.items()}

    cells = [f"q{round(100 * q)}" for q in QUANTILES]
    print(f"{args.problem}: largest g(x) per inequality family (0 is the bound; quantiles)")
    print("| source | family | active / holds % | " + " | ".join(cells) + " |")
    print("|---|---|---|" + "---|" * len(cells))
    for kind, share in (("datasets", "active_share"), ("checkpoints", "holds_share")):
        for source, families in report[kind].items():
            for family, f in families.items():
                print(f"| {source} | {family} | {100 * f[share]:.1f} | "
                      + " | ".join(f"{f[c]:+.4f}" for c in cells) + " |")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
