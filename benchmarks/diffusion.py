"""Diffusion generators: training-step cost of the hybrid loss, sampling overhead, DDIM vs DDPM.

    python benchmarks/diffusion.py [--problem tabletop] [--batch 512] [--candidates 1000]
        [--network default|mlp-paper|unet1d] [--threads 2] [--checkpoint PATH] [--compiled]

Every ratio is against a baseline measured in the same run:

1. training step at batch B (median ms): vanilla L_diff (baseline) against the hybrid loss
   (K_max = 500 and 100, every eligible row scored, and with ``violation_rows`` caps); and the
   one-time mu_GT table cost per training row, in epochs of vanilla training; with
   ``--compiled`` also the default hybrid loss with ``compile_violation`` (and its compile time);
   where a C compiler is found, also with ``native_violation`` (the kernel's build is in the
   warm-up step, untimed);
2. sampling C candidates with DDPM-500 and DDIM-50: samples/s against the network's own
   forward passes for the same work (one 2B-row call per step; the baseline), so the rest is
   scheduler and guidance overhead;
3. with ``--checkpoint``: feasible ratio (V < 1e-3) and mean V of DDIM-50 against DDPM-500 on
   held-out problems (``--train-problems``: on the training stream's first problems instead),
   with uniform sampling as a reference.

The data are synthetic (x uniform in the box, y from the training stream): step cost does
not depend on what the data say. Timings are wall clock on whatever else the machine runs.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from bench import registry, seeds
from generators.diffusion.networks import build_network, parameter_count
from generators.diffusion.settings import (
    ConstrainedTrainSettings,
    DiffusionSettings,
    NetworkSettings,
    TrainSettings,
    paper_network,
)
from generators.diffusion.training import Trainer

NETWORKS = {
    "default": NetworkSettings(),
    "mlp-paper": NetworkSettings(mlp_dims=(512, 512, 1024), time_dim=128, time_emb_dim=512,
                                 cond_hidden=256, cond_emb_dim=512),
    "unet1d": paper_network(),
}


def _dataset(problem, rows: int) -> SimpleNamespace:
    lower, upper = problem.bounds()
    rng = np.random.default_rng(0)
    x = rng.uniform(lower, upper, size=(rows, problem.n))
    y = seeds.training_params(problem, 0, rows)
    return SimpleNamespace(x=x, y=y, fingerprint="synthetic")


def training_steps(problem, network: NetworkSettings, batch: int, repeats: int,
                   compiled: bool = False) -> None:
    data = _dataset(problem, 4 * batch)
    common = {"network": network, "batch_size": batch, "device": "cpu"}
    table = {"mu_gt_draws": 4, "mu_gt_grid": 4}
    cases = [
        ("vanilla L_diff (baseline)", TrainSettings(**common)),
        ("hybrid K_max=500, all rows", ConstrainedTrainSettings(**common, **table,
                                                                violation_rows=None)),
        ("hybrid K_max=500, 128 (default)", ConstrainedTrainSettings(**common, **table)),
        ("hybrid K_max=500, 32 rows", ConstrainedTrainSettings(**common, **table,
                                                               violation_rows=32)),
        ("hybrid K_max=100, all rows", ConstrainedTrainSettings(
            **common, **table, k_max=100, lambda_vio=1.0, violation_rows=None)),
    ]
    if compiled:
        cases.append(("hybrid 128 (default), compiled V",
                      ConstrainedTrainSettings(**common, **table, compile_violation=True)))
    from generators.native import compiler

    if compiler() is not None:
        cases.append(("hybrid 128 (default), native V",
                      ConstrainedTrainSettings(**common, **table, native_violation=True)))
    print(f"\n1. training step, {problem.name} (n={problem.n}), batch {batch}, "
          f"{parameter_count(build_network(network, problem.n, problem.k)) / 1e6:.2f}M "
          f"parameters; median of {repeats} rounds, cases interleaved")
    with tempfile.TemporaryDirectory() as tmp:
        steps = []
        for i, (_, settings) in enumerate(cases):
            trainer = Trainer(problem, data, settings, Path(tmp) / str(i), "bench")
            trainer.setup()
            if i == 1:
                table_s = _table_seconds(trainer, **table)
            generator = torch.Generator().manual_seed(0)
            rows = trainer.train_rows[:batch]
            steps.append(lambda t=trainer, r=rows, g=generator: t.train_step(r, g, 0))
            started = time.perf_counter()
            steps[-1]()  # warm-up (and, for the compiled case, the compile)
            if getattr(settings, "compile_violation", False):
                compile_s = time.perf_counter() - started
                compiled_table_s = _table_seconds(trainer, **table)
            if getattr(settings, "native_violation", False):
                native_table_s = _table_seconds(trainer, **table)
        times = np.zeros((repeats, len(cases)))
        for r in range(repeats):
            for i, step in enumerate(steps):
                started = time.perf_counter()
                step()
                times[r, i] = 1e3 * (time.perf_counter() - started)
    ms = np.median(times, axis=0)
    print(f"   {'loss':32s} {'ms/step':>9s} {'vs vanilla':>10s}")
    for (label, _), value in zip(cases, ms, strict=True):
        print(f"   {label:32s} {value:9.1f} {value / ms[0]:10.2f}")
    per_row_draw = table_s / (len(data.x) * table["mu_gt_draws"] * table["mu_gt_grid"])
    vanilla_row = ms[0] / 1e3 / batch
    defaults = ConstrainedTrainSettings()
    evaluations = defaults.mu_gt_draws * defaults.mu_gt_grid
    print(f"   mu_GT table (once per run): {1e6 * per_row_draw:.1f} us per row, draw and k; "
          f"with the defaults (N={defaults.mu_gt_draws}, {defaults.mu_gt_grid} k) "
          f"{evaluations * per_row_draw / vanilla_row:.0f} vanilla epochs "
          f"(authors' N=100: {1600 * per_row_draw / vanilla_row:.0f})")
    if compiled:
        per_row_draw = compiled_table_s / (len(data.x) * table["mu_gt_draws"]
                                           * table["mu_gt_grid"])
        print(f"   compiled V: first step {compile_s:.0f} s (the compile; torch caches it); "
              f"mu_GT table {1e6 * per_row_draw:.1f} us per row, draw and k, "
              f"{evaluations * per_row_draw / vanilla_row:.0f} vanilla epochs with the defaults")
    if compiler() is not None:
        per_row_draw = native_table_s / (len(data.x) * table["mu_gt_draws"]
                                         * table["mu_gt_grid"])
        print(f"   native V: mu_GT table {1e6 * per_row_draw:.1f} us per row, draw and k, "
              f"{evaluations * per_row_draw / vanilla_row:.0f} vanilla epochs with the defaults")


def _table_seconds(trainer: Trainer, mu_gt_draws: int, mu_gt_grid: int) -> float:
    """Best of three computations of the mu_GT table for all of the trainer's rows."""
    from generators.diffusion.mu_gt import MuGTTable

    times = []
    for _ in range(3):
        started = time.perf_counter()
        MuGTTable.compute(trainer.schedule, trainer.violation, trainer.x0, trainer.y_raw, 500,
                          mu_gt_grid, mu_gt_draws, 1e-3, torch.Generator().manual_seed(0))
        times.append(time.perf_counter() - started)
    return min(times)


def sampling(problem, network: NetworkSettings, candidates: int, repeats: int) -> None:
    from generators.diffusion.model import DiffusionModel
    from generators.diffusion.normaliser import MinMaxNormaliser
    from generators.diffusion.settings import ScheduleSettings

    data = _dataset(problem, 64)
    torch.manual_seed(0)
    net = build_network(network, problem.n, problem.k).eval().requires_grad_(False)
    model = DiffusionModel(net, MinMaxNormaliser.fit(data.x, data.y), network,
                           ScheduleSettings())
    y = data.y[:10]
    per = -(-candidates // len(y))
    total = per * len(y)
    print(f"\n2. sampling {total} candidates ({len(y)} problems x {per}), guidance in one "
          "forward pass of 2B rows")
    print(f"   {'sampler':12s} {'s':>7s} {'samples/s':>10s} {'forward-only s':>15s} "
          f"{'overhead':>9s}")
    rows = torch.zeros((2 * total, problem.n))
    cond = torch.zeros((2 * total, problem.k))
    k = torch.zeros(2 * total, dtype=torch.long)

    def forwards(steps: int) -> None:
        with torch.no_grad():
            for _ in range(steps):
                net(rows, k, cond)

    def seconds(fn) -> float:
        started = time.perf_counter()
        fn()
        return time.perf_counter() - started

    model.sample(y[:1], 1, DiffusionSettings(sampler="ddim", steps=2), 0)  # imports, caches
    for sampler, steps in (("ddpm", 500), ("ddim", 50)):
        settings = DiffusionSettings(sampler=sampler, steps=steps, batch_size=total)
        # Interleaved, best of ``repeats``: the least disturbed run of each on a shared machine.
        run_s = base_s = math.inf
        for _ in range(repeats):
            run_s = min(run_s, seconds(lambda s=settings: model.sample(y, per, s, 0)))
            base_s = min(base_s, seconds(lambda steps=steps: forwards(steps)))
        print(f"   {sampler}-{steps:<7d} {run_s:7.2f} {total / run_s:10.1f} {base_s:15.2f} "
              f"{run_s / base_s - 1:9.1%}")


def feasibility(problem, checkpoint: str, problems: int, per: int, on_training: bool) -> None:
    from generators.diffusion import checkpoint as ckpt

    meta = ckpt.read_meta(ckpt.resolve(checkpoint))
    y = (seeds.training_params if on_training else seeds.held_out_params)(problem, 0, problems)
    which = "training-stream" if on_training else "held-out"
    print(f"\n3. {checkpoint} ({meta.generator}): {problems} {which} problems x {per}")
    print(f"   {'sampler':18s} {'s':>7s} {'mean V':>9s} {'feasible':>9s} {'vs ddpm':>8s}")
    baseline = None
    for sampler, steps in (("ddpm", 500), ("ddim", 50), ("uniform", 0)):
        generator = (registry.plugin_class("generator", "uniform")() if sampler == "uniform" else
                     registry.plugin_class("generator", meta.generator)(
                         {"checkpoint": checkpoint, "sampler": sampler, "steps": steps}))
        started = time.perf_counter()
        x = generator.sample(problem, y, per, seed=0)
        seconds = time.perf_counter() - started
        v = problem.violation(x.reshape(-1, problem.n), np.repeat(y, per, axis=0))
        feasible = float(np.mean(v < problem.settings.feasibility_tol))
        baseline = baseline if baseline is not None else feasible
        ratio = feasible / baseline if baseline else float("nan")
        label = f"{sampler}-{steps}" if steps else f"{sampler} (reference)"
        print(f"   {label:18s} {seconds:7.2f} {v.mean():9.3f} {1e3 * feasible:8.1f}‰ "
              f"{ratio:8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", default="tabletop")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="problem setting, e.g. horizon=40")
    parser.add_argument("--network", choices=list(NETWORKS), default="default")
    parser.add_argument("--batch", type=int, default=512)
    parser.add_argument("--candidates", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sample-repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--checkpoint", help="a trained checkpoint for the feasibility part")
    parser.add_argument("--problems", type=int, default=20)
    parser.add_argument("--per-problem", type=int, default=10)
    parser.add_argument("--train-problems", action="store_true",
                        help="score on the first training problems instead of held-out ones")
    parser.add_argument("--skip", action="append", default=[], choices=["train", "sample"])
    parser.add_argument("--compiled", action="store_true",
                        help="add the hybrid loss with compile_violation (minutes to compile "
                        "the first time)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from bench.cli.arguments import parse_settings

    network = NETWORKS[args.network]
    if args.checkpoint:
        from generators.diffusion import checkpoint as ckpt

        meta = ckpt.read_meta(ckpt.resolve(args.checkpoint))
        problem = registry.create_problem(meta.problem, meta.problem_settings)
        network = meta.network
    else:
        problem = registry.create_problem(args.problem, parse_settings(args.set))
    print(f"{problem.name}: n = {problem.n}, k = {problem.k}; network {network.kind} "
          f"{network.mlp_dims if network.kind == 'mlp' else network.unet_mults}; "
          f"{torch.get_num_threads()} threads")
    if "train" not in args.skip:
        training_steps(problem, network, args.batch, args.repeats, args.compiled)
    if "sample" not in args.skip:
        sampling(problem, network, args.candidates, args.sample_repeats)
    if args.checkpoint:
        feasibility(problem, args.checkpoint, args.problems, args.per_problem,
                    args.train_problems)


if __name__ == "__main__":
    main()
