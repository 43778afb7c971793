"""``bench train``: train a generator on a dataset. A user's mistake (a missing dataset, a
checkpoint for another problem, a corrupt file) is one line on stderr and exit code 2; what
training shows and reports comes from the generator (its ``describe_training``, ``progress``
and the :class:`~bench.generator.TrainSummary` its ``train`` returns)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from bench.cli import render
from bench.cli.arguments import count, nested, parse_settings, seed
from bench.errors import BenchError
from bench.settings import merged


def register(sub: Any) -> None:
    p_train = sub.add_parser("train", help="train a generator on a dataset")
    p_train.add_argument("--problem", required=True, help="registered problem name")
    p_train.add_argument("--generator", required=True,
                         help="a trainable generator (see 'bench list')")
    p_train.add_argument("--data", required=True, metavar="PATH",
                         help="dataset directory made by 'bench data'")
    p_train.add_argument("--epochs", type=count, help="epochs to train to (for the diffusion "
                         "generators: instead of their step budget)")
    p_train.add_argument("--device", choices=["auto", "cpu", "cuda"], help="default auto")
    p_train.add_argument("--seed", type=seed, help="seeds split, weights and noise (default 0)")
    p_train.add_argument("--out", metavar="DIR",
                         help="run directory (default runs/PROBLEM-GENERATOR-seedS)")
    p_train.add_argument("--resume", action="store_true",
                         help="continue the run in --out from its last checkpoint (one whose "
                         "last checkpoint was never written trains again from step 0)")
    p_train.add_argument("--preset", metavar="NAME", help="a named recipe of the generator "
                         "(see 'bench describe-generator'), e.g. paper; --train-set overrides")
    p_train.add_argument("--train-set", action="append", default=[], metavar="KEY=VALUE",
                         help="a training setting (bench describe-generator NAME lists them; "
                              "GROUP.KEY=VALUE sets one key of a group)")
    p_train.set_defaults(func=cmd_train, resume_hint="the same command with --resume "
                         "continues from the last checkpoint")


def trainable(name: str) -> Any:
    """The class of generator ``name``; one clear error if it cannot be trained."""
    from bench.generator import TrainableGenerator
    from bench.registry import names, plugin_class

    cls = plugin_class("generator", name)
    if not issubclass(cls, TrainableGenerator):
        listed = [n for n in names("generator") if _is_trainable(n, TrainableGenerator)]
        raise BenchError(f"generator '{name}' is not trainable; trainable: "
                         f"{', '.join(listed) or 'none registered'}")
    return cls


def _is_trainable(name: str, base: type) -> bool:
    from bench.registry import plugin_class

    try:
        return issubclass(plugin_class("generator", name), base)
    except BenchError:
        return False


def cmd_train(args: argparse.Namespace) -> int:
    from bench import dataset as data
    from bench.io import check_new_folder
    from bench.registry import create_problem

    create_problem(args.problem)  # an unknown name fails first, with its suggestion
    cls = trainable(args.generator)
    path = Path(args.data)
    meta = data.read_meta(path)
    if meta.spec.problem != args.problem:
        raise BenchError(f"{path} holds a dataset of '{meta.spec.problem}', not '{args.problem}'")
    problem = create_problem(args.problem, meta.spec.problem_settings)
    values = nested(parse_settings(args.train_set))
    if args.preset is not None:
        if args.preset not in cls.train_presets:
            known = ", ".join(cls.train_presets)
            listed = f"presets: {known}" if known else "it defines no presets"
            raise BenchError(f"generator '{cls.name}' has no training preset '{args.preset}'; "
                             f"{listed}")
        values = merged(cls.train_presets[args.preset], values)
    for key in ("epochs", "device", "seed"):
        if getattr(args, key) is not None:
            values[key] = getattr(args, key)
    settings = cls.train_settings(values)
    out = Path(args.out or f"runs/{problem.name}-{cls.name}-seed{settings.seed}")
    check_new_folder(out, "--out")
    dataset = data.load_dataset(path, problem)
    generator = cls()
    command = shlex.join(["bench", *sys.argv[1:]])

    console = render.console(stderr=True)
    plan = cls.describe_training(settings)
    header = (f"{problem.name}: training {cls.name} on {len(dataset.x)} solutions from {path} "
              + (f"({plan}) " if plan else "") + f"-> {out}")
    with render.TrainBar(console, header, cls.progress) as bar:
        summary = generator.train(problem, dataset, settings, out, resume=args.resume,
                                  on_progress=bar.update, command=command)
    loss = "-" if summary.validation_loss is None else f"{summary.validation_loss:.5g}"
    console.print(f"best checkpoint: {summary.checkpoint} (epoch {summary.best_epoch} of "
                  f"{summary.epochs}, validation loss {loss}, {summary.parameters:,} "
                  "parameters)")
    for note in summary.notes:
        console.print(note)
    console.print(f"sample with: bench sample --problem {problem.name} --generator {cls.name} "
                  f"--checkpoint {summary.checkpoint}")
    return 0


