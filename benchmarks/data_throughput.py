"""Dataset-generation throughput: solves per second with 1 and 2 local workers and with a
2-worker Dask LocalCluster, measured in one run on the same seeded work.

    python benchmarks/data_throughput.py [--problem tabletop] [--problems 24] [--starts 5]

Goals (issue 4): 2 workers >= 1.8x one worker; Dask >= 0.9x the process pool. Process start-up
and solver builds are inside the measurement, as a user would see them.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from bench import data
from bench.execution import ExecutionSettings
from bench.registry import create_problem, load


def _rate(spec: data.GenerationSpec, execution: ExecutionSettings) -> float:
    out = Path(tempfile.mkdtemp()) / "ds"
    try:
        start = time.perf_counter()
        meta = data.generate(spec, out, execution)
        return meta.rows / (time.perf_counter() - start)
    finally:
        shutil.rmtree(out.parent)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default="tabletop")
    parser.add_argument("--problems", type=int, default=24)
    parser.add_argument("--starts", type=int, default=5)
    args = parser.parse_args()
    problem = create_problem(args.problem)
    refiner = load("refiner", "ipopt")()
    spec = data.GenerationSpec(
        problem=problem.name, problem_settings=problem.settings.model_dump(mode="json"),
        refiner=refiner.name, refiner_settings=refiner.settings.model_dump(mode="json"),
        seed=0, problems=args.problems, starts=args.starts, problems_per_shard=2)
    one = _rate(spec, ExecutionSettings(workers=1))
    two = _rate(spec, ExecutionSettings(workers=2))
    dask = _rate(spec, ExecutionSettings(dask_local=2))
    print(f"{args.problem}: {args.problems} problems x {args.starts} starts")
    print(f"{'execution':28s} {'solves/s':>9s} {'ratio':>7s}")
    print(f"{'process pool, 1 worker':28s} {one:9.2f} {1.0:7.2f}  (baseline)")
    print(f"{'process pool, 2 workers':28s} {two:9.2f} {two / one:7.2f}  (goal >= 1.8)")
    print(f"{'dask LocalCluster, 2':28s} {dask:9.2f} {dask / two:7.2f}  (vs 2-worker pool, "
          "goal >= 0.9)")


if __name__ == "__main__":
    main()
