"""The tiny end-to-end pipeline of ``tests/test_regression.py``, shared with
``benchmarks/regression_spread.py`` (which measures how far its figures move across CPUs).

Three stages, each through the real CLI: ``bench data`` (8 tabletop problems at horizon 10 x
3 uniform starts, IPOPT), ``bench train`` (a 63k-parameter ddpm on those solutions), and
``bench run`` of uniform and a *committed* tiny ddpm checkpoint (``PINNED``) refined by IPOPT.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from tests.conftest import REPO, run_bench

EXPECTED = REPO / "tests" / "expected"
PINNED = EXPECTED / "e2e-tabletop-ddpm.safetensors"
PROBLEM = ["--problem", "tabletop", "--set", "horizon=10"]
NET = {"network.mlp_dims": [32, 32, 64], "network.groups": 4, "network.time_dim": 16,
       "network.time_emb_dim": 16, "network.cond_hidden": 16, "network.cond_emb_dim": 16}
# select_best_by: the criterion the pinned figures were made with (the default is now "last")
TRAIN = {"batch_size": 8, "checkpoint_every": 50, "select_best_by": "val_loss", **NET}
EPOCHS, TRAIN_SEED = 150, 0
SAMPLING = {"sampler": "ddim", "steps": 20, "guidance_weight": 4.0}  # pinned, not the defaults
RUN_PROBLEMS, RUN_PER_PROBLEM = 6, 8


def bench(*args: str) -> Any:
    result = run_bench(*args, env={"COLUMNS": "200", "OMP_NUM_THREADS": "1"}, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return result


def make_dataset(root: Path) -> Path:
    # --backoff 0: the spec the pinned figures were made with (the default preset now backs
    # tabletop's solutions off by 0.02; docs/measurements/models.md#recipe)
    bench("data", *PROBLEM, "--problems", "8", "--starts", "3", "--seed", "0",
          "--backoff", "0", "--workers", "1", "--out", str(root / "data"))
    return root / "data"


def train(data: Path, out: Path) -> Path:
    sets = [arg for key, value in TRAIN.items()
            for arg in ("--train-set", f"{key}={json.dumps(value)}")]
    bench("train", "--problem", "tabletop", "--generator", "ddpm", "--data", str(data),
          "--epochs", str(EPOCHS), "--device", "cpu", "--seed", str(TRAIN_SEED),
          "--out", str(out), *sets)
    return out


def train_in_process(data: Path, out: Path) -> Path:
    """What :func:`train` runs, in this process (so a benchmark can perturb it)."""
    from bench import dataset as datasets
    from bench.cli.arguments import nested
    from bench.registry import create_problem
    from generators.ddpm import DDPMGenerator

    meta = datasets.read_meta(data)
    problem = create_problem("tabletop", meta.spec.problem_settings)
    settings = DDPMGenerator.train_settings(
        nested({**TRAIN, "epochs": EPOCHS, "device": "cpu", "seed": TRAIN_SEED}))
    DDPMGenerator().train(problem, datasets.load_dataset(data, problem), settings, out)
    return out


def held_out_violation(checkpoint: Path) -> np.ndarray:
    """V of the ``RUN_PROBLEMS x RUN_PER_PROBLEM`` candidates ``bench run`` would draw."""
    from bench import seeds
    from bench.registry import create_problem, plugin_class

    problem = create_problem("tabletop", {"horizon": 10})
    generator = plugin_class("generator", "ddpm")({"checkpoint": str(checkpoint), **SAMPLING})
    y = seeds.held_out_params(problem, 0, RUN_PROBLEMS)
    x = generator.sample(problem, y, RUN_PER_PROBLEM, seed=0)
    return problem.violation(x.reshape(-1, problem.n), np.repeat(y, RUN_PER_PROBLEM, axis=0))


def training_figures(out: Path) -> dict[str, float]:
    meta = json.loads((out / "best.json").read_text())
    v = held_out_violation(out / "best.safetensors")
    return {"best_val_loss": float(meta["best_val_loss"]), "v_mean": float(np.mean(v)),
            "v_median": float(np.median(v))}


def run_pinned(root: Path, run_id: str) -> Path:
    """``bench run`` of uniform and the pinned checkpoint, IPOPT, into ``root/run_id``."""
    bench("run", *PROBLEM, "--generator", "uniform", "ddpm",
          "--generator-set", f"ddpm.checkpoint={PINNED}",
          *[arg for key, value in SAMPLING.items()
            for arg in ("--generator-set", f"ddpm.{key}={value}")],
          "--refiner", "ipopt", "--problems", str(RUN_PROBLEMS),
          "--per-problem", str(RUN_PER_PROBLEM), "--workers", "1", "--no-plots",
          "--out", str(root), "--run-id", run_id)
    return root / run_id


TABLE1 = ("samples", "v_mean", "v_std", "v_q25", "feasible_permille")
TABLE2 = ("samples", "success", "best_of_k", "iterations_median", "optima_per_instance",
          "gap_mean")


def run_aggregates(run_dir: Path) -> dict[str, dict[str, dict[str, float]]]:
    """Table 1 per generator and Table 2 per generator/refiner, from the run's rows."""
    from bench.reporting import tables
    from bench.running.store import read_results

    manifest, table = read_results(run_dir)
    rows = tables.Rows.from_table(table)
    t1 = tables.table1(rows, manifest.generators, 1e-3)
    t2 = tables.table2(rows, manifest.generators, manifest.config.refiners)
    return {"table1": {r["generator"]: {k: float(r[k]) for k in TABLE1} for r in t1},
            "table2": {f"{r['generator']}/{r['refiner']}": {k: float(r[k]) for k in TABLE2}
                       for r in t2}}


def refine_stored_candidates(run_dir: Path, generator: str, noise_scale: float,
                             rng: np.random.Generator) -> dict[str, float]:
    """Table 2 figures of ``generator``/ipopt when the run's stored candidates are refined again
    after adding N(0, (noise_scale * box span)^2) to them (the runner's own worker task)."""
    import pyarrow as pa

    from bench.registry import create_problem
    from bench.reporting import tables
    from bench.running.store import part_table, read_results
    from bench.running.tasks import RefineJob, refine_part

    manifest, _ = read_results(run_dir)
    config = manifest.config
    problem = create_problem(config.problem, config.problem_settings)
    lower, upper = problem.bounds()
    candidates = np.load(run_dir / "candidates" / f"s0-{generator}.npy")
    from bench import seeds

    y = seeds.held_out_params(problem, config.seed, config.problems)
    parts = []
    for i in range(config.problems):
        x0 = problem.clip(candidates[i] + noise_scale * (upper - lower)
                          * rng.standard_normal(candidates[i].shape))
        job = RefineJob(problem=problem.name, problem_settings=config.problem_settings,
                        refiner="ipopt", refiner_settings={}, grace=5.0, instance=i,
                        generator=generator, seed=config.seed, model_seed=0)
        result = refine_part(job, y[i], x0)
        parts.append(part_table(run_dir.name, problem, (0, generator, "ipopt", i), y[i],
                                 x0, result["rows"], sample_time_s=0.0))
    rows = tables.Rows.from_table(pa.concat_tables(parts))
    (row,) = tables.table2(rows, [generator], ["none", "ipopt"])
    return {k: float(row[k]) for k in TABLE2}
