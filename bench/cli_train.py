"""``bench train`` and ``bench sample``: train a generator on a dataset, draw candidates from it.

:func:`register` adds both subcommands to the ``bench`` parser. Like every command, a user's
mistake (a missing dataset, a checkpoint for another problem, a corrupt file) is one line on
stderr and exit code 2. Nothing heavy is imported until a command runs.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.errors import BenchError, ConfigError


def register(subparsers: Any) -> None:
    """Add ``train`` and ``sample`` to the subparsers of the ``bench`` command."""
    p_train = subparsers.add_parser("train", help="train a diffusion generator on a dataset")
    p_train.add_argument("--problem", required=True, help="registered problem name")
    p_train.add_argument("--generator", required=True,
                         help="a trainable generator, e.g. ddpm or constrained")
    p_train.add_argument("--data", required=True, metavar="PATH",
                         help="dataset directory made by 'bench data'")
    p_train.add_argument("--epochs", type=int, help="epochs to train to (default 200)")
    p_train.add_argument("--device", choices=["auto", "cpu", "cuda"], help="default auto")
    p_train.add_argument("--seed", type=int, help="seeds split, weights and noise (default 0)")
    p_train.add_argument("--out", metavar="DIR",
                         help="run directory (default runs/PROBLEM-GENERATOR-seedS)")
    p_train.add_argument("--resume", action="store_true",
                         help="continue the run in --out from its last checkpoint")
    p_train.add_argument("--train-set", action="append", default=[], metavar="KEY=VALUE",
                         help="a training setting, e.g. lambda_vio=1, k_max=100, "
                              "network.mlp_dims=[256,256,512], precision=bf16")
    p_train.set_defaults(func=cmd_train, resume_hint="the same command with --resume "
                         "continues from the last checkpoint")

    p_sample = subparsers.add_parser(
        "sample", help="draw candidates for held-out problems and summarise their violation")
    p_sample.add_argument("--problem", required=True, help="registered problem name")
    p_sample.add_argument("--generator", default="ddpm")
    p_sample.add_argument("--checkpoint", metavar="PATH",
                          help="a .safetensors checkpoint or a run directory (default: the "
                               "shipped one)")
    p_sample.add_argument("--problems", type=int, default=5, help="held-out problems")
    p_sample.add_argument("--per-problem", type=int, default=10, help="candidates per problem")
    p_sample.add_argument("--seed", type=int, default=0,
                          help="draws the held-out problems and the samples")
    p_sample.add_argument("--out", metavar="FILE", help="write samples to FILE (.npz or "
                                                       ".parquet)")
    p_sample.add_argument("--sampler", choices=["ddpm", "ddim", "dpm"])
    p_sample.add_argument("--steps", type=int, help="reverse steps (default: all K)")
    p_sample.add_argument("--guidance-weight", type=float,
                          help="w of (w + 1) eps(y) - w eps(null); 0 = conditional model")
    p_sample.add_argument("--device", choices=["auto", "cpu", "cuda"])
    p_sample.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                          help="a problem setting (default: the checkpoint's)")
    p_sample.add_argument("--generator-set", action="append", default=[], metavar="KEY=VALUE",
                          help="a generator setting, e.g. guidance_rescale=0, batch_size=256")
    p_sample.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p_sample.set_defaults(func=cmd_sample)


def nested(values: dict[str, Any]) -> dict[str, Any]:
    """``{"network.kind": "mlp"}`` -> ``{"network": {"kind": "mlp"}}``."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        *parents, last = key.split(".")
        node = out
        for part in parents:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"setting '{part}' is not a group of settings")
            node = child
        node[last] = value
    return out


def _trainable(name: str) -> Any:
    from bench.generator import TrainableGenerator
    from bench.registry import load, names

    cls = load("generator", name)
    if not issubclass(cls, TrainableGenerator):
        trainable = [n for n in names("generator")
                     if _is_trainable(n, TrainableGenerator)]
        raise BenchError(f"generator '{name}' is not trainable; trainable: "
                         f"{', '.join(trainable) or 'none'}")
    return cls


def _is_trainable(name: str, base: type) -> bool:
    from bench.registry import load

    try:
        return issubclass(load("generator", name), base)
    except BenchError:
        return False


def checkpoint_meta(path: Path) -> dict[str, Any]:
    """A checkpoint's metadata JSON (beside its .safetensors, or best.json of a run directory),
    read as plain data: the core does not import a generator plugin to print it."""
    file = path / "best.json" if path.is_dir() else path.with_suffix(".json")
    if not file.is_file():
        raise BenchError(f"checkpoint {path} has no metadata file {file.name}")
    try:
        meta = json.loads(file.read_text())
    except (ValueError, UnicodeDecodeError) as err:
        raise BenchError(f"checkpoint metadata {file} is corrupt: {err}") from None
    if not isinstance(meta, dict):
        raise BenchError(f"checkpoint metadata {file} is corrupt: not an object")
    return meta


# ---- bench train ----------------------------------------------------------------------------
def cmd_train(args: argparse.Namespace) -> int:
    from bench import data
    from bench.cli import parse_settings
    from bench.registry import create_problem

    create_problem(args.problem)  # an unknown name fails first, with its suggestion
    cls = _trainable(args.generator)
    path = Path(args.data)
    meta = data.read_meta(path)
    if meta.spec.problem != args.problem:
        raise BenchError(f"{path} holds a dataset of '{meta.spec.problem}', not '{args.problem}'")
    problem = create_problem(args.problem, meta.spec.problem_settings)
    values = nested(parse_settings(args.train_set))
    for key in ("epochs", "device", "seed"):
        if getattr(args, key) is not None:
            values[key] = getattr(args, key)
    settings = cls.train_settings(values)
    out = Path(args.out or f"runs/{problem.name}-{cls.name}-seed{settings.seed}")
    dataset = data.load_dataset(path, problem)
    generator = cls()
    command = shlex.join(["bench", *sys.argv[1:]])

    from rich.console import Console

    console = Console(stderr=True)
    header = (f"{problem.name}: training {cls.name} on {len(dataset.x)} solutions from {path} "
              f"({settings.network.kind} network, {settings.epochs} epochs, batch "
              f"{settings.batch_size}) -> {out}")
    with _TrainBar(console, header) as bar:
        best = generator.train(problem, dataset, settings, out, resume=args.resume,
                               on_progress=bar.update, command=command)
    best_meta = checkpoint_meta(best)
    console.print(f"best checkpoint: {best} (epoch {best_meta['best_epoch']} of "
                  f"{settings.epochs}, validation loss {best_meta['best_val_loss']:.5g}, "
                  f"{best_meta['parameters']:,} parameters)")
    console.print(f"sample with: bench sample --problem {problem.name} --generator {cls.name} "
                  f"--checkpoint {best}")
    return 0


class _TrainBar:
    """A rich progress bar over all steps of the run, showing L_diff and L_vio.

    The header is printed with the first event, so a run refused before it starts (an
    existing run directory, say) prints only its one error line.
    """

    def __init__(self, console: Any, header: str) -> None:
        self.console, self.header = console, header
        from bench.progress import progress_bar

        self.progress = progress_bar(console, "{task.description}", "losses")
        self.tasks: dict[str, Any] = {}

    def __enter__(self) -> _TrainBar:
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.tasks:
            self.progress.__exit__(*exc)

    def update(self, event: Any) -> None:
        if not self.tasks:
            self.console.print(self.header)
            self.progress.__enter__()
        if event.phase == "mu_gt":
            task = self._task("mu_GT table", event.steps)
            self.progress.update(task, completed=event.step, losses="k grid points")
            return
        task = self._task("training", event.epochs * event.steps)
        text = f"epoch {event.epoch}/{event.epochs}  L_diff {event.l_diff:.4f}"
        if not math.isnan(event.l_vio) and event.l_vio:
            text += f"  L_vio {event.l_vio:.3g}  V/mu_GT {event.ratio:.3g}"
        if not math.isnan(event.best_val_loss):
            text += f"  best val {event.best_val_loss:.4f}"
        self.progress.update(task, completed=(event.epoch - 1) * event.steps + event.step,
                             losses=text)

    def _task(self, name: str, total: int) -> Any:
        if name not in self.tasks:
            self.tasks[name] = self.progress.add_task(name, total=total, losses="")
        return self.tasks[name]


# ---- bench sample ---------------------------------------------------------------------------
def cmd_sample(args: argparse.Namespace) -> int:
    from bench import seeds
    from bench.cli import parse_settings
    from bench.registry import create_problem, load

    if args.problems < 1 or args.per_problem < 1:
        raise ConfigError("--problems and --per-problem must be at least 1")
    problem_settings = parse_settings(args.set)
    cls = load("generator", args.generator)
    if args.checkpoint and not problem_settings:
        ckpt_meta = checkpoint_meta(Path(args.checkpoint))
        if ckpt_meta.get("problem") == args.problem:
            problem_settings = ckpt_meta.get("problem_settings") or {}
    problem = create_problem(args.problem, problem_settings or None)
    values = parse_settings(args.generator_set)
    for key in ("checkpoint", "sampler", "steps", "guidance_weight", "device"):
        if getattr(args, key) is not None:
            values[key] = getattr(args, key)
    generator = cls(values or None)
    reason = generator.ready(problem)
    if reason:
        raise BenchError(reason)
    if args.out and not Path(args.out).resolve().parent.is_dir():
        raise BenchError(f"--out: folder {Path(args.out).parent} does not exist")
    if args.out and Path(args.out).suffix not in (".npz", ".parquet"):
        raise ConfigError(f"--out must end in .npz or .parquet, got '{args.out}'")
    y = seeds.held_out_params(problem, args.seed, args.problems)
    started = time.perf_counter()
    x = generator.sample(problem, y, args.per_problem, seed=args.seed)
    seconds = time.perf_counter() - started
    flat_y = np.repeat(y, args.per_problem, axis=0)
    violation = np.asarray(problem.violation(x.reshape(-1, problem.n), flat_y))
    summary = violation_summary(violation, problem.settings.feasibility_tol)
    info = {"problem": problem.name, "problem_settings": problem.settings.model_dump(mode="json"),
            "generator": generator.name, "settings": generator.settings.model_dump(mode="json"),
            "seed": args.seed, "problems": args.problems, "per_problem": args.per_problem,
            "sample_time_s": seconds, **summary}
    if args.out:
        write_samples(Path(args.out), x, y, violation.reshape(x.shape[:2]), info)
        info["out"] = args.out
    if args.json:
        print(json.dumps(info))
        return 0
    from rich.console import Console

    s = generator.settings
    how = (f"{getattr(s, 'sampler', '')}, {getattr(s, 'steps', None) or 'all'} steps, "
           f"w={getattr(s, 'guidance_weight', '')}" if hasattr(s, "sampler") else "")
    Console().print(
        f"{problem.name}: {x.shape[0] * x.shape[1]} samples ({args.problems} held-out problems "
        f"x {args.per_problem}) from {generator.name}{f' ({how})' if how else ''} in "
        f"{seconds:.2f} s: V mean {summary['mean']:.4g} ± {summary['std']:.4g}, 25% quantile "
        f"{summary['p25']:.4g}, feasible {summary['feasible_per_mille']:.1f}‰ "
        f"(V < {problem.settings.feasibility_tol:g})"
        + (f"; wrote {args.out}" if args.out else ""))
    return 0


def violation_summary(violation: np.ndarray, tol: float) -> dict[str, float]:
    """Mean, std, 25% quantile and feasible ratio (per mille, V < tol): the paper's Table 1."""
    v = np.asarray(violation, dtype=float).reshape(-1)
    finite = v[np.isfinite(v)]
    return {"mean": float(np.mean(v)), "std": float(np.std(v)),
            "p25": float(np.quantile(finite, 0.25)) if finite.size else math.inf,
            "feasible_per_mille": 1e3 * float(np.mean(v < tol))}


def write_samples(path: Path, x: np.ndarray, y: np.ndarray, violation: np.ndarray,
                  info: dict[str, Any]) -> None:
    """x (m, per, n), y (m, k) and V (m, per) to .npz or .parquet, atomically."""
    from bench.io import write_atomic

    if path.suffix == ".npz":
        buffer = io.BytesIO()
        np.savez(buffer, x=x, y=y, violation=violation, info=np.array(json.dumps(info)))
        write_atomic(path, buffer.getvalue())
        return
    import pyarrow as pa
    import pyarrow.parquet as pq

    m, per, n = x.shape
    def fixed(values: np.ndarray, width: int) -> Any:
        return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), width)

    table = pa.table({
        "problem_index": np.repeat(np.arange(m), per), "candidate": np.tile(np.arange(per), m),
        "y": fixed(np.repeat(y, per, axis=0), y.shape[1]), "x": fixed(x, n),
        "violation": violation.reshape(-1)})
    table = table.replace_schema_metadata({"trajbench": json.dumps(info)})
    buffer = pa.BufferOutputStream()
    pq.write_table(table, buffer)
    write_atomic(path, buffer.getvalue().to_pybytes())
