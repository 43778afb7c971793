"""Which training recipe makes the diffusion generators learn their condition on a CPU.

Each variant changes one factor of the recipe (``BASE``) and is trained with several seeds on
subsets of one ``bench data`` dataset; every model is scored on fixed problems of the
*validation* stream (disjoint from the training and the test streams, so choosing a recipe
never looks at the problems the leaderboards report). Printed per variant: mean +- std over
seeds of V mean, V 25% quantile, feasible per mille, the share of samples whose goal groups
hold, for tabletop the share that ends nearest the goal corner, and the training time.

    python benchmarks/recipe_ablation.py --problem tabletop --data data/tabletop-1000x4 \\
        --small-data data/tabletop-100x10 --seeds 0 1 2 --workers 2 --json ablation.json

``--keep DIR`` keeps each trained run (DIR/VARIANT-seedS), so an interrupted ablation resumes
and a finished model can be scored again; ``--sample NAME=JSON`` scores every variant's models
under more sampling settings (the screen scores with DDIM-50, the shipped models sample with
DDPM-500).

``--small-data`` is today's default dataset (100 problems x 10 starts), for that variant.
Variants that change only sampling (guidance weight, sampler) reuse the base models.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

CORNERS = np.array([[1.0, 1.0], [1.0, 9.0], [9.0, 1.0], [9.0, 9.0]])

# The recipe every variant starts from: bench train's and bench data's defaults (the
# shipped models'); each variant below changes one factor.
BASE: dict[str, Any] = {"data": "1000x4", "generator": "ddpm", "train": {}, "sampling": {}}
TRAINING_VARIANTS: dict[str, dict[str, Any]] = {
    "base": {},
    "prediction epsilon (the paper)": {"train": {"schedule": {"prediction_type": "epsilon"}}},
    "data 2000 x 2 (more problems)": {"data": "2000x2"},
    "prediction v": {"train": {"schedule": {"prediction_type": "v_prediction"}}},
    "data 100 x 10 (today's default)": {"data": "100x10"},
    "data 1000 x 1": {"data": "1000x1"},
    "data 1000 x 4, each problem's best solution only": {"data": "1000x4 best"},
    "lr constant, no warm-up": {"train": {"lr_schedule": "constant", "warmup_steps": 0}},
    "steps 1500": {"train": {"steps": 1500}},
    "width 512, 512": {"train": {"network": {"mlp_dims": [512, 512]}}},
}
SAMPLING_VARIANTS: dict[str, dict[str, Any]] = {
    "guidance w = 1": {"guidance_weight": 1.0},
    "guidance w = 4 (authors' scale 5)": {"guidance_weight": 4.0},
    "sampler DDIM-50": {"sampler": "ddim", "steps": 50},
}


def merged(base: dict[str, Any], change: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in change.items():
        out[key] = merged(out[key], value) if isinstance(value, dict) and isinstance(
            out.get(key), dict) else value
    return out


def subset(path: Path, problems: int, starts: int, problem: Any, best_only: bool = False) -> Any:
    """The kept rows of the first ``problems`` instances and ``starts`` starts of a dataset;
    with ``best_only``, each problem's lowest-objective row alone (one local optimum per y)."""
    from bench.columns import to_matrix
    from bench.dataset import Dataset, read_rows
    from bench.running import data

    meta = data.read_meta(path)
    if problems > meta.spec.problems or starts > meta.spec.starts:
        raise SystemExit(f"{path} has {meta.spec.problems} x {meta.spec.starts}; "
                         f"{problems} x {starts} asked for")
    table = read_rows(path, meta)
    index = table["problem_index"].to_numpy()
    start = table["start"].to_numpy()
    keep = table["kept"].to_numpy() & (index < problems) & (start < starts)
    table = table.filter(keep)
    if best_only:
        index, objective = table["problem_index"].to_numpy(), table["objective"].to_numpy()
        order = np.lexsort((objective, index))  # by problem, then objective
        first = order[np.r_[True, index[order][1:] != index[order][:-1]]]
        table = table.take(np.sort(first))
    n, k = len(table["x"][0]), len(table["y"][0])
    return Dataset(meta=meta, x=to_matrix(table["x"], n), y=to_matrix(table["y"], k),
                        problem_index=table["problem_index"].to_numpy(),
                        objective=table["objective"].to_numpy(),
                        solve_time_s=table["solve_time_s"].to_numpy())


def score(problem: Any, model: Any, sampling: dict[str, Any], problems: int,
          per_problem: int, refiner: str | None = None) -> dict[str, float]:
    """Held-out figures of one model on the validation stream; with ``refiner``, also the
    samples' figures as its warm starts (see :func:`refined`)."""
    from bench import seeds
    from generators.diffusion.evaluation import VALIDATION_STREAM
    from generators.diffusion.settings import DiffusionSettings

    y = seeds.params(problem, VALIDATION_STREAM, 0, range(problems))
    started = time.perf_counter()
    x = problem.clip(model.sample(y, per_problem, DiffusionSettings(**sampling), seed=0))
    sample_s = time.perf_counter() - started
    flat_x, flat_y = x.reshape(-1, problem.n), np.repeat(y, per_problem, axis=0)
    v = np.asarray(problem.violation(flat_x, flat_y), float)
    tol = problem.settings.feasibility_tol
    groups = problem.violation_by_family(flat_x, flat_y)
    goal = np.all([g < tol for name, g in groups.items() if "goal" in name], axis=0)
    out = {"v_mean": float(v.mean()), "v_q25": float(np.quantile(v, 0.25)),
           "v_median": float(np.median(v)), "feasible_permille": 1e3 * float(np.mean(v < tol)),
           "goal_satisfied": float(goal.mean()),
           "spread": spread(problem, x),
           "sample_ms_per_candidate": 1e3 * sample_s / len(flat_x),
           **{f"V {name}": float(g.mean()) for name, g in groups.items()}}
    if problem.name == "tabletop":
        final = problem.rollout(flat_x, flat_y)[:, -1, :2]
        nearest = CORNERS[np.argmin(((final[:, None] - CORNERS) ** 2).sum(-1), axis=1)]
        out["right_corner"] = float(np.mean(np.all(nearest == flat_y[:, -2:], axis=1)))
    if refiner:
        out.update(refined(problem, flat_x, flat_y, per_problem, refiner))
    return out


def refined(problem: Any, x: np.ndarray, y: np.ndarray, per_problem: int, refiner: str,
            settings: dict[str, Any] | None = None) -> dict[str, float]:
    """Samples x (B, n) of parameters y (B, k), ``per_problem`` consecutive rows per problem, as
    warm starts of the refiner named (its default settings, or ``settings``): the share that
    succeeds (converged and V < the problem's tolerance, as Table 2 counts it), the median
    solve seconds, and the distinct local optima per problem among the successes (Table 3's
    count)."""
    from bench.registry import plugin_class
    from bench.reporting.tables import optima_count

    solver = plugin_class("refiner", refiner)(settings)
    solver.prepare(problem)
    results = [solver.refine(problem, yi, xi) for xi, yi in zip(x, y, strict=True)]
    success = np.array([r.success for r in results])
    objective = np.array([r.objective if r.success else np.nan for r in results], float)
    optima = [optima_count(o) for o in objective.reshape(-1, per_problem)]
    return {"refined_success": float(success.mean()),
            "refined_median_s": float(np.median([r.solve_time_s for r in results])),
            "optima_per_problem": float(np.mean(optima))}


def spread(problem: Any, x: np.ndarray) -> float:
    """How far apart one problem's samples lie: the standard deviation of each entry of x over
    a problem's samples (x of shape (problems, per_problem, n)), divided by the entry's bound
    range, averaged over entries and problems. Uniform samples give about 0.27 at 10 per
    problem (1/sqrt(12) = 0.29 in the limit); a model that draws one path per problem gives 0."""
    lower, upper = problem.bounds()
    width = np.where(np.isfinite(upper - lower) & (upper > lower), upper - lower, np.nan)
    return float(np.nanmean(x.std(axis=1) / width))


def slug(name: str) -> str:
    """A variant's name as a folder name."""
    return re.sub(r"[^A-Za-z0-9]+", "-", name).strip("-").lower()


def train_and_score(job: dict[str, Any]) -> dict[str, Any]:
    """One (variant, seed): train in a temporary folder, score every sampling variant."""
    import torch

    from bench.registry import create_problem, plugin_class

    torch.set_num_threads(1)
    problem = create_problem(job["problem"])
    name = job["recipe"]["data"]
    best_only = name.endswith(" best")  # "1000x4 best": each problem's best solution only
    name = name.removesuffix(" best")
    path = Path(job["datasets"][name])
    if re.fullmatch(r"\d+x\d+", name):  # the first P problems x S starts of a dataset
        problems, starts = (int(v) for v in name.split("x"))
    else:  # a dataset named by --dataset NAME=PATH, whole
        from bench.running import data

        spec = data.read_meta(path).spec
        problems, starts = spec.problems, spec.starts
    dataset = subset(path, problems, starts, problem, best_only)
    cls = plugin_class("generator", job["recipe"]["generator"])
    settings = cls.train_settings({**job["recipe"]["train"], "seed": job["seed"],
                                   "device": "cpu"})
    generator = cls()
    with contextlib.ExitStack() as stack:
        if job.get("keep"):  # a kept run that finished is scored again, not retrained
            out = str(Path(job["keep"]) / f"{slug(job['variant'])}-seed{job['seed']}")
        else:
            out = stack.enter_context(tempfile.TemporaryDirectory())
        started = time.perf_counter()
        kept = Path(out) / "best.safetensors"
        if job.get("reuse"):  # a run made with exactly this recipe (the rebuild script's)
            from generators.diffusion import checkpoint

            path = Path(job["reuse"].format(seed=job["seed"]))
            recorded = checkpoint.read_meta(path).training  # settings it predates: as it ran
            made = type(settings)(**settings.as_recorded(recorded)).model_dump(mode="json")
            wanted = settings.model_dump(mode="json")
            differ = sorted(k for k in wanted if k not in ("device", "checkpoint_every")
                            and made.get(k) != wanted[k])
            if differ:
                raise SystemExit(f"{path} was not trained with the recipe of "
                                 f"{job['variant']!r}: {differ}")
            generator.use_checkpoint(path, problem)
            train_s = math.nan
        elif job.get("keep") and kept.is_file() and (Path(out) / "done").is_file():
            generator.use_checkpoint(kept, problem)
            train_s = float((Path(out) / "done").read_text())
        else:
            if job.get("keep") and Path(out).exists():
                shutil.rmtree(out)  # an interrupted run: train it again from the start
            generator.train(problem, dataset, settings, Path(out))
            train_s = time.perf_counter() - started
            if job.get("keep"):
                (Path(out) / "done").write_text(f"{train_s}\n")
        model = generator.model(problem)
        scores = {name: score(problem, model, sampling, job["problems"], job["per_problem"],
                              job.get("refine") if name == "base" else None)
                  for name, sampling in job["samplings"].items()}
    final = model.meta.history[-1]
    buckets = {f"k {b.k_low}-{b.k_high}": b.x0_error for b in final.buckets}
    return {"variant": job["variant"], "seed": job["seed"], "rows": len(dataset.x),
            "train_s": train_s, "scores": scores, "x0_error_by_noise": buckets}


def summary(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean and std over seeds of each figure, per (training variant, sampling variant)."""
    rows = []
    for variant in dict.fromkeys(r["variant"] for r in results):
        runs = [r for r in results if r["variant"] == variant]
        for sampling in runs[0]["scores"]:
            label = (variant if sampling == "base" else
                     sampling if variant == "base" else f"{variant}, {sampling}")
            figures: dict[str, tuple[float, float]] = {}
            for name in runs[0]["scores"][sampling]:
                values = np.array([r["scores"][sampling][name] for r in runs])
                figures[name] = (float(values.mean()),
                                 float(values.std(ddof=1)) if len(values) > 1 else math.nan)
            train = np.array([r["train_s"] for r in runs], float) / 60
            rows.append({"variant": label, "seeds": len(runs), "rows": runs[0]["rows"],
                         "train_min": float(train.mean()), **figures})
    return rows


def markdown(rows: list[dict[str, Any]], problem: str) -> str:
    def pm(value: tuple[float, float], digits: int, scale: float = 1.0) -> str:
        mean, std = value[0] * scale, value[1] * scale
        return f"{mean:.{digits}f} +- {std:.{digits}f}" if not math.isnan(std) else \
            f"{mean:.{digits}f}"

    corner = problem == "tabletop"
    warm = any("refined_success" in r for r in rows)
    header = ["variant", "seeds", "training rows", "V mean", "V 25% quantile",
              "feasible (per mille)", "goal holds %"] + (["right corner %"] if corner else []) \
        + ["spread"] + (["refined success %", "refined median s", "optima per problem"]
                        if warm else []) + ["train min", "sample ms / candidate"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        cells = [r["variant"], str(r["seeds"]), str(r["rows"]), pm(r["v_mean"], 2),
                 pm(r["v_q25"], 2), pm(r["feasible_permille"], 1),
                 pm(r["goal_satisfied"], 1, 100)]
        if corner:
            cells.append(pm(r["right_corner"], 1, 100))
        cells.append(pm(r["spread"], 3) if "spread" in r else "-")
        if warm:
            cells += ([pm(r["refined_success"], 1, 100), pm(r["refined_median_s"], 3),
                       pm(r["optima_per_problem"], 2)] if "refined_success" in r
                      else ["-", "-", "-"])
        train = "-" if math.isnan(r["train_min"]) else f"{r['train_min']:.1f}"
        cells += [train, f"{r['sample_ms_per_candidate'][0]:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", required=True)
    parser.add_argument("--data", required=True, help="dataset with at least 1000 x 4")
    parser.add_argument("--small-data", required=True, help="dataset of 100 x 10")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variants", nargs="+", help="training variants (default: all)")
    parser.add_argument("--problems", type=int, default=100, help="validation problems")
    parser.add_argument("--per-problem", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--generator", default="ddpm")
    parser.add_argument("--json", metavar="FILE", help="write every result here")
    parser.add_argument("--base-runs", metavar="PATTERN", help="checkpoints of the base recipe "
                        "to score instead of training it, e.g. "
                        "runs/tabletop-ddpm-seed{seed}/best.safetensors")
    parser.add_argument("--runs", action="append", default=[], metavar="VARIANT=PATTERN",
                        help="as --base-runs, for another variant (checked against its recipe), "
                             "e.g. 'one step=generators/checkpoints/twocar-constrained"
                             ".safetensors' with --seeds 0")
    parser.add_argument("--dataset", action="append", default=[], metavar="PxS=PATH",
                        help="another dataset a variant's 'data' may name, e.g. 4000x2=PATH (its "
                        "first 4,000 problems x 2 starts) or backoff=PATH (all of it)")
    parser.add_argument("--extra", action="append", default=[], metavar="NAME=JSON",
                        help="an ad hoc training variant, e.g. 'steps 12000={\"train\": "
                             "{\"steps\": 12000}}'")
    parser.add_argument("--keep", metavar="DIR", help="keep every trained run in "
                        "DIR/VARIANT-seedS; a finished one is scored again, not retrained")
    parser.add_argument("--sample", action="append", default=[], metavar="NAME=JSON",
                        help="score every variant's models with these sampling settings too, "
                             "e.g. 'DDPM-500={\"sampler\": \"ddpm\", \"steps\": null}'")
    parser.add_argument("--refine", metavar="REFINER", help="also refine each model's samples "
                        "(its own sampling settings) with this refiner, e.g. ipopt: success, "
                        "median solve seconds, distinct optima per problem")
    args = parser.parse_args()
    if args.refine:  # a wrong name is one line now, not a crash after the trainings
        from bench.errors import BenchError
        from bench.registry import plugin_class

        try:
            reason = plugin_class("refiner", args.refine).skip()
        except BenchError as err:
            parser.error(str(err))
        if reason:
            parser.error(f"refiner '{args.refine}' cannot run: {reason}")
    runs = dict(item.split("=", 1) for item in args.runs)
    if args.base_runs:
        runs.setdefault("base", args.base_runs)
    extra_samplings = {}
    for item in args.sample:
        name, _, change = item.partition("=")
        extra_samplings[name] = json.loads(change)
    for item in args.extra:
        name, _, change = item.partition("=")
        TRAINING_VARIANTS[name] = json.loads(change)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    base = merged(BASE, {"generator": args.generator})
    datasets = {base["data"]: args.data, "1000x1": args.data, "100x10": args.small_data}
    datasets.update(dict(item.split("=", 1) for item in args.dataset))
    chosen = args.variants or list(TRAINING_VARIANTS)
    chosen += [item.partition("=")[0] for item in args.extra if item.partition("=")[0]
               not in chosen]
    jobs = []
    for variant in chosen:
        recipe = merged(base, TRAINING_VARIANTS[variant])
        samplings = {"base": recipe["sampling"]}
        samplings.update({name: merged(recipe["sampling"], change)
                          for name, change in extra_samplings.items()})
        if variant == "base":
            samplings.update({name: merged(recipe["sampling"], change)
                              for name, change in SAMPLING_VARIANTS.items()})
        jobs += [{"problem": args.problem, "variant": variant, "seed": seed, "recipe": recipe,
                  "datasets": datasets, "samplings": samplings, "problems": args.problems,
                  "per_problem": args.per_problem,
                  "reuse": runs.get(variant),
                  "keep": args.keep, "refine": args.refine}
                 for seed in args.seeds]
    started = time.perf_counter()
    results = []
    with ProcessPoolExecutor(args.workers) as pool:
        for result in pool.map(train_and_score, jobs):
            results.append(result)
            print(f"done {result['variant']} seed {result['seed']} "
                  f"({result['train_s'] / 60:.1f} min): "
                  f"{json.dumps(result['scores']['base'])}; x0 error by noise level "
                  f"{json.dumps(result['x0_error_by_noise'])}", flush=True)
    rows = summary(results)
    print(f"\n{args.problem}: {len(jobs)} trainings in {(time.perf_counter() - started) / 60:.0f}"
          f" min; figures on {args.problems} validation problems x {args.per_problem} samples "
          "(mean +- std over seeds)\n")
    print(markdown(rows, args.problem))
    if args.json:
        Path(args.json).write_text(json.dumps({"base": base, "results": results,
                                               "summary": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
