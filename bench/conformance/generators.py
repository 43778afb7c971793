"""The checks every generator must pass: candidates of the right shape, finite, in the box
bounds and seeded; clear errors on bad input; and, for a trainable generator, settings a
training run can start from (with ``train``: a whole train, save, load and sample round trip
on the suite's reference problem)."""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.conformance.core import Skip, check
from bench.errors import BenchError, ShapeError
from bench.generator import Generator, TrainableGenerator
from bench.problem import Problem


@dataclass
class GeneratorSubject:
    """A generator under test, the problem it samples for, and whether to train it."""

    name: str
    make: Callable[[Mapping[str, Any] | None], Generator]
    problem: Problem
    train: bool = False
    train_settings: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.generator = self.make(None)
        self.checkpoint: Path | None = None  # set once the round trip has trained a model
        self.folder: Any = None

    def fresh(self) -> Generator:
        """A new generator with the same settings (and the trained checkpoint, if any)."""
        generator = self.make(None)
        if self.checkpoint is not None:
            generator.use_checkpoint(self.checkpoint, self.problem)
        return generator

    def ready(self) -> None:
        """Skip a check that samples when the generator cannot sample for this problem."""
        reason = self.generator.ready(self.problem)
        if reason:
            raise Skip(f"cannot sample for {self.problem.name}: {reason}")


@check("generator")
def check_train_round_trip(subject: GeneratorSubject) -> None:
    """(with ``--train``) train on exact solutions of the reference problem, save, and load
    the checkpoint into a fresh generator, which the sampling checks then use."""
    cls = type(subject.generator)
    if not issubclass(cls, TrainableGenerator):
        raise Skip("not a trainable generator")
    if not subject.train:
        raise Skip("training not asked for (bench check --train)")
    from bench.conformance.reference import ReferenceTransfer

    problem = subject.problem
    if not isinstance(problem, ReferenceTransfer):
        raise Skip("the round trip trains on the reference problem's exact solutions only")
    dataset = reference_dataset(problem, 64)
    values = {"epochs": 1, "device": "cpu", "seed": 0, **subject.train_settings}
    settings = cls.train_settings(values)
    subject.folder = tempfile.TemporaryDirectory(prefix="bench-check-")
    summary = subject.generator.train(problem, dataset, settings,
                                      Path(subject.folder.name) / "run")
    assert Path(summary.checkpoint).is_file(), "train() kept no checkpoint file"
    subject.checkpoint = Path(summary.checkpoint)
    subject.generator = subject.fresh()
    reason = subject.generator.ready(problem)
    assert reason is None, f"after use_checkpoint, ready() says: {reason}"


@check("generator")
def check_ready(subject: GeneratorSubject) -> None:
    """ready(problem) answers None or a reason (a string), without raising."""
    reason = subject.generator.ready(subject.problem)
    assert reason is None or (isinstance(reason, str) and reason), \
        f"ready() returned {reason!r}; expected None or a non-empty reason"


@check("generator")
def check_samples(subject: GeneratorSubject) -> None:
    """sample() gives (m, per_problem, n) finite candidates inside the box bounds."""
    subject.ready()
    problem = subject.problem
    y = problem.sample_params(np.random.default_rng(0), 2)
    x = subject.generator.sample(problem, y, 3, seed=0)
    assert isinstance(x, np.ndarray), f"sample() returned {type(x).__name__}, not an array"
    assert x.shape == (2, 3, problem.n), f"sample() gave {x.shape}, expected (2, 3, {problem.n})"
    assert np.all(np.isfinite(x)), "sample() gave non-finite candidates"
    lower, upper = problem.bounds()
    slack = 1e-6 * np.maximum(1.0, np.abs(upper - lower))
    outside = (x < lower - slack) | (x > upper + slack)
    assert not outside.any(), f"{int(outside.sum())} entries of {x.size} leave the box " \
        "bounds (the runner scores candidates as they are; clip or clamp them)"


@check("generator")
def check_seeded(subject: GeneratorSubject) -> None:
    """The same seed gives the same candidates."""
    subject.ready()
    problem = subject.problem
    y = problem.sample_params(np.random.default_rng(1), 2)
    a = subject.generator.sample(problem, y, 2, seed=5)
    b = subject.fresh().sample(problem, y, 2, seed=5)
    assert np.array_equal(a, b), "two generators with the same settings and seed disagree"


@check("generator")
def check_bad_input(subject: GeneratorSubject) -> None:
    """y of the wrong shape and per_problem < 1 raise ShapeError, not something obscure."""
    problem = subject.problem
    y = problem.sample_params(np.random.default_rng(2), 2)
    for bad_y, per, what in ((np.ones((2, problem.k + 1)), 1, "y with k + 1 columns"),
                             (y, 0, "per_problem = 0")):
        try:
            subject.generator.sample(problem, bad_y, per, seed=0)
        except ShapeError:
            continue
        except BenchError as err:
            raise AssertionError(f"{what} raised {type(err).__name__}, not ShapeError") from None
        raise AssertionError(f"sample() accepted {what}")


@check("generator")
def check_model_seed(subject: GeneratorSubject) -> None:
    """for_model_seed(s) gives a generator of the same kind (runs over several models)."""
    other = subject.generator.for_model_seed(1)
    assert isinstance(other, type(subject.generator)), \
        f"for_model_seed(1) returned {type(other).__name__}"
    assert other.settings.model_dump(mode="json") is not None


@check("generator")
def check_training_settings(subject: GeneratorSubject) -> None:
    """A trainable generator's TrainSettings validate with defaults and have epochs, device
    and seed (the options of ``bench train``)."""
    cls = type(subject.generator)
    if not issubclass(cls, TrainableGenerator):
        raise Skip("not a trainable generator")
    settings = cls.train_settings()
    missing = {"epochs", "device", "seed"} - set(type(settings).model_fields)
    assert not missing, f"TrainSettings lacks {sorted(missing)} (bench train sets them)"


def reference_dataset(problem: Any, rows: int) -> Any:
    """A training set of the reference problem's exact optima (no solver involved)."""
    from bench.dataset import Dataset, DatasetMeta, GenerationSpec
    from bench.provenance import library_versions

    y = problem.sample_params(np.random.default_rng(0), rows)
    optima = [problem.optimum(row) for row in y]
    spec = GenerationSpec(problem=problem.name,
                          problem_settings=problem.settings.model_dump(mode="json"),
                          refiner="closed-form", refiner_settings={}, seed=0, problems=rows,
                          starts=1, problems_per_shard=rows)
    meta = DatasetMeta(spec=spec, versions=library_versions(), created="conformance",
                       complete=True, rows=rows, kept=rows)
    return Dataset(meta=meta, x=np.array([x for x, _ in optima]), y=y,
                   problem_index=np.arange(rows), objective=np.array([j for _, j in optima]),
                   solve_time_s=np.zeros(rows))
