"""Problem symmetries (bench/symmetry.py) and training on them (``train.augment``)."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from bench.conformance.core import registered, run_check
from bench.conformance.problems import ProblemSubject
from bench.errors import BenchError
from bench.registry import create_problem, plugin_class
from bench.symmetry import Symmetry, close, group
from problems.tabletop import Tabletop

SMALL = {"horizon": 10}
TINY_NET = {"mlp_dims": [32, 32], "groups": 4, "time_dim": 16, "time_emb_dim": 16,
            "cond_hidden": 16, "cond_emb_dim": 16}


def _symmetry_check(problem) -> tuple[str, str]:
    check = next(c for c in registered("problem") if c.name == "symmetries")
    result = run_check(check, ProblemSubject(problem.name, lambda _: problem, registered=False))
    return result.outcome, result.message


@pytest.mark.parametrize(("name", "settings", "size"), [
    ("tabletop", None, 48), ("tabletop", {"start": [5.0, 4.0]}, 12),
    ("tabletop", {"start": [4.0, 4.0]}, 12), ("tabletop", {"start": [4.0, 4.5]}, 6),
    ("twocar", None, 4), ("twocar", {"starts": [[0.0, 10.0], [9.0, 10.0]]}, 2)])
def test_group_sizes_follow_the_settings(name, settings, size):
    """Tabletop: D4 x S3 with the start at the table's centre; a mirror only about a centred
    axis, the swap only on the diagonal. Two-car: the mirror only while the starts, goals and
    obstacle range are mirror images."""
    elements = group(create_problem(name, settings))
    assert len(elements) == size
    assert elements[0].name == "identity"


def test_the_problems_without_symmetries_skip_the_check():
    assert _symmetry_check(create_problem("cartpole", SMALL))[0] == "skipped"


class _ControlsForgotten(Tabletop):
    """Mirrors the scene but not the controls: the trajectory no longer follows."""

    name = "tabletop-controls-forgotten"

    def symmetries(self):
        y = {2 * i: (2 * i, -1.0, 10.0) for i in range(4)}
        y[12] = (12, -1.0, 10.0)
        return [Symmetry.build("mirror x without the controls", self.n, self.k, y=y)]


class _SegmentObstacleExchanged(Tabletop):
    """Exchanges obstacle 4 (on the start-goal segment) with obstacle 1: the NLP is the same,
    the distribution of y is not."""

    name = "tabletop-segment-exchanged"

    def symmetries(self):
        return [Symmetry.build("exchange obstacles 1 and 4", self.n, self.k,
                               y=self._obstacle_order([3, 1, 2, 0]))]


def test_the_check_catches_a_map_that_changes_the_nlp():
    outcome, message = _symmetry_check(_ControlsForgotten(SMALL))
    assert outcome == "failed", message
    assert "V(g(x), g(y)) against V(x, y)" in message


def test_the_check_catches_a_map_that_changes_the_distribution_of_y():
    outcome, message = _symmetry_check(_SegmentObstacleExchanged(SMALL))
    assert outcome == "failed" and "sample_params draws g(y) unlike y" in message


def test_a_map_that_is_not_a_permutation_is_refused():
    with pytest.raises(BenchError, match="not a permutation"):
        Symmetry("bad", np.array([0, 0]), np.ones(2), np.zeros(2), np.arange(1), np.ones(1),
                 np.zeros(1))
    with pytest.raises(BenchError, match="signs"):
        Symmetry("bad", np.arange(2), np.array([1.0, 0.5]), np.zeros(2), np.arange(1),
                 np.ones(1), np.zeros(1))
    twocar = create_problem("twocar", SMALL)
    with pytest.raises(BenchError, match="the problem has n"):
        close([Symmetry.identity(3, twocar.k)], twocar.n, twocar.k)


def test_closure_composes_in_order():
    """(a then b)(x) = b(a(x)), and the closure holds every product of its elements."""
    problem = create_problem("tabletop", SMALL)
    elements = group(problem)
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=problem.n), rng.normal(size=problem.k)
    a, b = elements[5], elements[17]
    ab = a.then(b)
    np.testing.assert_array_equal(ab.apply_x(x), b.apply_x(a.apply_x(x)))
    np.testing.assert_array_equal(ab.apply_y(y), b.apply_y(a.apply_y(y)))
    keys = {g.key() for g in elements}
    assert all(g.then(h).key() in keys for g in elements[:8] for h in elements)


@pytest.mark.parametrize("name", ["tabletop", "twocar"])
def test_a_mapped_solution_is_a_solution_of_the_mapped_problem(name):
    """The reason augmentation is sound: g(x*) is a local optimum of P_{g(y)} with x*'s cost.
    IPOPT started there converges as fast as from x* on P_y, at the same cost. (Started at
    g(x0) instead, IPOPT's iterates follow x0's only up to rounding, which at a choice of
    side around an obstacle can lead to another local optimum: the solutions of uniform
    starts are equivariant in distribution, not start by start.)"""
    problem = create_problem(name, SMALL)
    refiner = plugin_class("refiner", "ipopt")()
    rng = np.random.default_rng(2)
    y = problem.sample_params(rng, 1)[0]
    lower, upper = problem.bounds()
    base = refiner.refine(problem, y, rng.uniform(lower, upper))
    assert base.success, base.message
    again = refiner.refine(problem, y, base.x)  # what a warm start at a solution costs
    for g in group(problem)[1:]:
        start = g.apply_x(base.x)
        mapped = refiner.refine(problem, g.apply_y(y), start)
        assert mapped.success, (g.name, mapped.message)
        assert mapped.iterations <= again.iterations + 1, (g.name, mapped.iterations)
        np.testing.assert_allclose(mapped.objective, base.objective, rtol=1e-7, atol=1e-9)
        # the controls off their bounds may slide along the optimal set (J is t alone)
        np.testing.assert_allclose(mapped.x, start, atol=1e-3, err_msg=g.name)


@pytest.mark.parametrize("name", ["tabletop", "twocar"])
def test_the_augmenter_maps_normalised_rows_as_the_symmetry_maps_raw_ones(name):
    from generators.diffusion.augment import Augmenter, fit_normaliser

    problem = create_problem(name, SMALL)
    elements = group(problem)
    rng = np.random.default_rng(1)
    y = problem.sample_params(rng, 40)
    lower, upper = problem.bounds()
    x = rng.uniform(lower, upper, size=(40, problem.n)) * 0.8
    normaliser = fit_normaliser(x, y, elements)
    augmenter = Augmenter(elements, normaliser, torch.device("cpu"))
    which = torch.arange(40) % len(elements)
    as32 = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    gx, gy, gy_raw = augmenter(which, as32(normaliser.normalise_x(x)),
                               as32(normaliser.normalise_y(y)), as32(y))
    want_x = np.stack([elements[int(w)].apply_x(x[r]) for r, w in enumerate(which)])
    want_y = np.stack([elements[int(w)].apply_y(y[r]) for r, w in enumerate(which)])
    # float32 rounding of values up to ~20 in size
    np.testing.assert_allclose(normaliser.unnormalise_x(gx.double().numpy()), want_x, atol=1e-5)
    np.testing.assert_allclose(gy_raw.numpy(), want_y, atol=1e-5)
    np.testing.assert_allclose(gy.numpy(), normaliser.normalise_y(want_y), atol=1e-6)
    # fitted on the images, the normaliser is symmetric: g is a signed permutation there
    np.testing.assert_allclose(augmenter.x_scale.abs().numpy(), 1.0, atol=1e-6)
    np.testing.assert_allclose(augmenter.x_shift.numpy(), 0.0, atol=1e-6)


def test_augmented_training_records_it_and_trains(tmp_path):
    """A real run with augment on tabletop: the checkpoint says so, the normalisation spans
    the images (u_x and u_y ranges symmetric and equal), and the steps see mapped rows."""
    from bench.dataset import load_dataset
    from bench.running import data
    from bench.running.execution import ExecutionSettings
    from generators.diffusion import checkpoint, training
    from generators.diffusion.settings import TrainSettings

    problem = create_problem("tabletop", SMALL)
    refiner = plugin_class("refiner", "ipopt")()
    spec = data.GenerationSpec(problem="tabletop",
                               problem_settings=problem.settings.model_dump(mode="json"),
                               refiner="ipopt",
                               refiner_settings=refiner.settings.model_dump(mode="json"),
                               seed=0, problems=4, starts=2, problems_per_shard=4)
    data.generate(spec, tmp_path / "data", ExecutionSettings(workers=1))
    dataset = load_dataset(tmp_path / "data", problem)
    settings = TrainSettings(network=TINY_NET, steps=3, batch_size=8, held_out_problems=0,
                             device="cpu", augment=True)
    trainer = training.Trainer(problem, dataset, settings, tmp_path / "run", "ddpm")
    trainer.run()
    meta = checkpoint.read_meta(tmp_path / "run" / training.BEST)
    assert meta.training["augment"] is True
    low, high = np.array(meta.normaliser.x_low), np.array(meta.normaliser.x_high)
    u_low, u_high = low[1:].reshape(-1, 2), high[1:].reshape(-1, 2)
    np.testing.assert_allclose(u_low, -u_high, atol=1e-12)
    np.testing.assert_allclose(u_low[:, 0], u_low[:, 1], atol=1e-12)
    g_low, g_high = meta.normaliser.y_low[12:], meta.normaliser.y_high[12:]
    assert g_low == pytest.approx([1.0, 1.0]) and g_high == pytest.approx([9.0, 9.0])
    # a training step maps rows; validation does not
    rows = trainer.train_rows[:8]
    seen = []
    trainer.augmenter = _Recorder(trainer.augmenter, seen)
    trainer.train_step(rows, torch.Generator().manual_seed(0), 3)
    trainer.validate()
    assert len(seen) == 1 and len(seen[0]) == len(rows)


class _Recorder:
    """An augmenter that notes the elements it draws and the rows it returns."""

    def __init__(self, inner, seen):
        self.inner, self.seen, self.outputs = inner, seen, []

    def draw(self, rows, generator):
        return self.inner.draw(rows, generator)

    def __call__(self, which, *rows):
        self.seen.append(which)
        self.outputs.append(self.inner(which, *rows))
        return self.outputs[-1]


def _random_rows(problem, count):
    """A dataset stand-in for the trainer: candidates in the box, sampled y, a fingerprint."""
    rng = np.random.default_rng(0)
    lower, upper = problem.bounds()
    x = rng.uniform(lower, upper, size=(count, problem.n))
    return SimpleNamespace(x=x, y=problem.sample_params(rng, count), fingerprint="rows")


def test_augment_on_a_problem_without_symmetries_trains_as_without(tmp_path):
    """Cart-pole declares none: the same losses, step for step, with augment on or off."""
    from generators.diffusion import training
    from generators.diffusion.settings import TrainSettings

    problem = create_problem("cartpole", SMALL)
    rows = _random_rows(problem, 24)
    losses = []
    for augment in (False, True):
        settings = TrainSettings(network=TINY_NET, steps=4, batch_size=8, held_out_problems=0,
                                 device="cpu", augment=augment)
        trainer = training.Trainer(problem, rows, settings, tmp_path / f"run-{augment}", "ddpm")
        trainer.setup()
        assert trainer.augmenter is None
        generator = torch.Generator().manual_seed(0)
        losses.append([trainer.train_step(trainer.train_rows[:8], generator, s).total.item()
                       for s in range(4)])
    assert losses[0] == losses[1]


def test_describe_lists_the_symmetries():
    out = subprocess.run([sys.executable, "-m", "bench", "describe", "tabletop", "--json"],
                         capture_output=True, text=True, check=True)
    info = json.loads(out.stdout)
    assert info["symmetry_group_size"] == 48
    assert "swap x and y" in info["symmetries"]


def test_the_hybrid_loss_scores_v_on_the_mapped_rows(tmp_path):
    """Under augment, the constrained model's L_vio sees the mapped y (in the problem's units)
    of the rows it scores, and mu_GT of the rows themselves."""
    from generators.diffusion import training
    from generators.diffusion.settings import ConstrainedTrainSettings

    problem = create_problem("tabletop", SMALL)
    settings = ConstrainedTrainSettings(network=TINY_NET, batch_size=8, device="cpu",
                                        mu_gt_draws=2, mu_gt_grid=3, held_out_problems=0,
                                        augment=True)
    trainer = training.Trainer(problem, _random_rows(problem, 16), settings, tmp_path / "run",
                               "constrained")
    trainer.setup()
    recorder, scored_y, violation = _Recorder(trainer.augmenter, []), [], trainer.violation

    def recording_violation(x, y_raw):
        scored_y.append(y_raw)
        return violation(x, y_raw)

    trainer.augmenter, trainer.violation = recorder, recording_violation
    terms = trainer.train_step(trainer.train_rows[:8], torch.Generator().manual_seed(1), 0)
    assert torch.isfinite(terms.total) and len(recorder.outputs) == 1 and scored_y
    y_mapped = recorder.outputs[0][2]
    for y in scored_y:  # each scored row's y is one of the batch's mapped ones
        hits = (y[:, None, :] == y_mapped[None, :, :]).all(-1).any(-1)
        assert bool(hits.all())
    assert not torch.equal(y_mapped, trainer.y_raw[trainer.train_rows[:8]])
