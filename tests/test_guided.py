"""Sampling-time constraint handling: ``guided`` (steering a trained model with grad V) and
polishing (projected steps on V), on the committed tiny tabletop checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bench import seeds
from bench.registry import create_problem, plugin_class
from generators.diffusion.model import DiffusionModel
from generators.diffusion.steering import ConstraintSteering
from generators.polish import PolishSettings, polish
from tests.e2e import PINNED

SETTINGS = {"horizon": 10}


@pytest.fixture(scope="module")
def problem():
    return create_problem("tabletop", SETTINGS)


@pytest.fixture(scope="module")
def y(problem):
    return seeds.held_out_params(problem, 0, 4)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim", "dpm"])
def test_guidance_step_zero_without_polish_is_the_base_model(problem, y, sampler):
    sampling = {"checkpoint": str(PINNED), "sampler": sampler, "steps": 20}
    base = plugin_class("generator", "ddpm")(sampling)
    guided = plugin_class("generator", "guided")({**sampling, "base": "ddpm",
                                                  "guidance_step": 0.0, "polish_steps": 0})
    np.testing.assert_array_equal(guided.sample(problem, y, 3, seed=7),
                                  base.sample(problem, y, 3, seed=7))


@pytest.mark.parametrize("backend", ["torch", "casadi"])
def test_one_steering_step_lowers_v_and_its_gradient_is_v_s(problem, y, backend):
    model = DiffusionModel.from_checkpoint(PINNED, torch.device("cpu"))
    normaliser = model.normaliser
    rng = np.random.default_rng(0)
    x = rng.uniform(*problem.bounds(), size=(6, problem.n))
    yy = np.repeat(y[:2], 3, axis=0)
    x0 = torch.as_tensor(normaliser.normalise_x(x), dtype=torch.float64).clamp(-1, 1)
    yt = torch.as_tensor(yy, dtype=torch.float64)
    steering = ConstraintSteering(problem=problem, step=0.02, margin=0.0, backend=backend)
    grad = steering.gradient(x0, yt, normaliser)

    def v(z):
        return problem.violation(normaliser.unnormalise_x(z), yt)

    h = 1e-6
    for row, column in [(0, 0), (1, 5), (4, problem.n - 1)]:
        up, down = x0.clone(), x0.clone()
        up[row, column] += h
        down[row, column] -= h
        numeric = float((v(up)[row] - v(down)[row]) / (2 * h))
        assert float(grad[row, column]) == pytest.approx(numeric, rel=1e-4, abs=1e-6)
    moved = steering.move(x0, yt, normaliser, size=0.02)
    assert torch.all(v(moved) < v(x0))
    assert float((moved - x0).pow(2).mean(dim=1).sqrt().max()) <= 0.02 + 1e-9


@pytest.mark.parametrize("name", ["tabletop", "twocar", "cartpole", "quadrotor"])
def test_both_backends_give_the_same_v_and_gradient(name):
    """CasADi's symbolic V (the refiners' graph) and torch's batched V, with the margin, and
    V is the problem's own: relaxed equalities (cart-pole) and per-group relaxations
    (quadrotor) included."""
    from generators.violation_gradient import value_and_gradient

    problem = create_problem(name)
    rng = np.random.default_rng(3)
    x = torch.as_tensor(rng.uniform(*problem.bounds(), size=(8, problem.n)))
    y = torch.as_tensor(seeds.held_out_params(problem, 0, 8))
    v_t, g_t = value_and_gradient(problem, x, y, 1e-3, "torch")
    v_c, g_c = value_and_gradient(problem, x, y, 1e-3, "casadi")
    assert v_c.dtype == g_c.dtype == torch.float64
    np.testing.assert_allclose(v_c, v_t, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(v_t, problem.violation(x.numpy(), y.numpy()), rtol=1e-9)
    np.testing.assert_allclose(g_c, g_t, rtol=1e-7, atol=1e-7 * float(g_t.abs().max()))


def test_the_compiled_backend_gives_the_torch_v_and_gradient(monkeypatch):
    """The ``compiled`` backend's wiring (graph capture with dynamic shapes, V and the margin's
    gradient through it) on two batch sizes; the "eager" compile backend keeps this quick,
    inductor's kernels are timed by benchmarks/violation_speed.py --compiled."""
    from generators import violation_gradient as vg

    monkeypatch.setattr(vg, "COMPILE_BACKEND", "eager")
    # short rollouts trace quickly; quadrotor relaxes its groups by different amounts
    for problem in (create_problem("twocar", {"horizon": 8}),
                    create_problem("quadrotor", {"horizon": 6})):
        rng = np.random.default_rng(4)
        for rows in (6, 9):
            x = torch.as_tensor(rng.uniform(*problem.bounds(), size=(rows, problem.n)))
            y = torch.as_tensor(seeds.held_out_params(problem, 0, rows))
            v_t, g_t = vg.value_and_gradient(problem, x, y, 1e-3, "torch")
            v_c, g_c = vg.value_and_gradient(problem, x, y, 1e-3, "compiled")
            assert not g_c.requires_grad and g_c.shape == (rows, problem.n)
            np.testing.assert_allclose(v_c, v_t, rtol=1e-12)
            np.testing.assert_allclose(g_c, g_t, rtol=1e-12, atol=1e-12)
        # one graph: a break (the relaxations once were read inside) splits the kernels
        explained = torch._dynamo.explain(vg._core(problem, 1e-3))(x, y)
        assert explained.graph_count == 1 and explained.graph_break_count == 0


@pytest.mark.parametrize("sampler", ["ddpm", "ddim", "dpm"])
def test_steering_lowers_v_with_every_sampler(problem, y, sampler):
    sampling = {"checkpoint": str(PINNED), "sampler": sampler, "steps": 20, "base": "ddpm",
                "polish_steps": 0}
    guided = plugin_class("generator", "guided")
    free = guided({**sampling, "guidance_step": 0.0}).sample(problem, y, 8, seed=1)
    steered = guided({**sampling, "guidance_step": 0.3}).sample(problem, y, 8, seed=1)
    flat_y = np.repeat(y, 8, axis=0)
    v_free = problem.violation(free.reshape(-1, problem.n), flat_y)
    v_steered = problem.violation(steered.reshape(-1, problem.n), flat_y)
    assert v_steered.mean() < 0.5 * v_free.mean()


def test_polish_never_leaves_the_box_and_never_raises_v(problem):
    rng = np.random.default_rng(1)
    lower, upper = problem.bounds()
    y = problem.sample_params(rng, 40)
    x = rng.uniform(lower - 0.2 * (upper - lower), upper, size=(40, problem.n))
    x = problem.clip(x)
    x[3] = np.nan
    before = problem.violation(x, y)
    for steps, lr in ((1, 0.5), (30, 0.02), (60, 0.3)):
        out = polish(problem, x, y, PolishSettings(steps=steps, lr=lr))
        finite = np.isfinite(out).all(axis=1)
        assert np.all((out[finite] >= lower) & (out[finite] <= upper))
        after = problem.violation(out, y)
        assert np.all(after[finite] <= before[finite])
        assert np.isnan(out[3]).all()  # a non-finite candidate is left alone
    assert np.mean(after < 1e-3) > np.mean(before < 1e-3)


def test_polished_wraps_any_generator(problem, y):
    polished = plugin_class("generator", "polished")
    raw = plugin_class("generator", "uniform")().sample(problem, y, 5, seed=int(
        np.random.default_rng(2).integers(0, 2**63 - 1)))
    out = polished({"base": "uniform", "polish_steps": 40}).sample(problem, y, 5, seed=2)
    flat_y = np.repeat(y, 5, axis=0)
    assert np.all(problem.violation(out.reshape(-1, problem.n), flat_y)
                  <= problem.violation(raw.reshape(-1, problem.n), flat_y))
    assert polished({"base": "knn"}).ready(problem).startswith("knn needs a dataset")


def test_systematic_resampling_keeps_equal_weights_and_drops_impossible_particles():
    from generators.diffusion.steering import systematic_resample

    generator = torch.Generator().manual_seed(0)
    equal = systematic_resample(torch.zeros(6, dtype=torch.float64), generator)
    assert equal.tolist() == list(range(6))  # one draw per 1/m of mass: each particle once
    inf = torch.tensor([0.0, -torch.inf, -torch.inf, 0.0], dtype=torch.float64)
    got = systematic_resample(inf, generator)
    assert sorted(got.tolist()) == [0, 0, 3, 3]
    skewed = systematic_resample(torch.log(torch.tensor([0.7, 0.1, 0.1, 0.1],
                                                        dtype=torch.float64)), generator)
    assert (skewed == 0).sum() in (2, 3)  # floor or ceil of m w_0 = 2.8


def test_resampling_stays_within_a_problem_and_prefers_low_v(problem, y):
    """Particles of one problem (rows with the same y) replace each other, never rows of
    another problem; with a strong lambda the lowest-V particle of each problem survives."""
    from generators.diffusion.normaliser import MinMaxNormaliser
    from generators.diffusion.settings import ScheduleSettings

    rows = np.repeat(y[:2], 4, axis=0)
    x = problem.clip(np.random.default_rng(3).uniform(*problem.bounds(), size=(8, problem.n)))
    normaliser = MinMaxNormaliser.fit(np.vstack([x, np.stack(problem.bounds())]), rows)
    v = problem.violation(x, rows)
    x0 = torch.as_tensor(normaliser.normalise_x(x), dtype=torch.float32)
    steering = ConstraintSteering(problem=problem, step=0.0, resample_interval=1,
                                  resample_strength=1e6)
    hook = steering.for_rows(rows, normaliser, ScheduleSettings())
    generator = torch.Generator().manual_seed(0)
    assert hook.resample(x0, 10, 0, True, generator) is None  # never after the last step
    chosen = hook.resample(x0, 10, 0, False, generator).numpy()
    assert set(chosen[:4]) == {int(np.argmin(v[:4]))}
    assert set(chosen[4:]) == {4 + int(np.argmin(v[4:]))}


def test_resampling_lowers_v_and_needs_a_stochastic_sampler(problem, y):
    sampling = {"checkpoint": str(PINNED), "sampler": "ddpm", "steps": 20, "base": "ddpm",
                "polish_steps": 0, "guidance_step": 0.0}
    guided = plugin_class("generator", "guided")
    flat_y = np.repeat(y, 8, axis=0)
    free = guided(sampling).sample(problem, y, 8, seed=1)
    resampled = guided({**sampling, "resample_interval": 2,
                        "resample_strength": 10.0}).sample(problem, y, 8, seed=1)
    v_free = problem.violation(free.reshape(-1, problem.n), flat_y)
    v_resampled = problem.violation(resampled.reshape(-1, problem.n), flat_y)
    assert v_resampled.mean() < v_free.mean()
    for bad in ({"sampler": "dpm"}, {"sampler": "ddim", "eta": 0.0}):
        with pytest.raises(Exception, match="stochastic sampler"):
            guided({**sampling, **bad, "resample_interval": 2})


def test_redraw_replaces_only_infeasible_candidates_and_never_raises_their_v(problem, y):
    """Round 0 is the draw without redraw (same seed); each later round replaces a failing
    candidate only by a lower-V draw of the same problem, and leaves feasible ones alone."""
    sampling = {"checkpoint": str(PINNED), "sampler": "ddim", "steps": 10, "base": "ddpm",
                "guidance_step": 0.0, "polish_steps": 60, "polish_lr": 0.05}
    guided = plugin_class("generator", "guided")
    flat_y = np.repeat(y, 6, axis=0)
    once = guided(sampling).sample(problem, y, 6, seed=4)
    again = guided({**sampling, "redraw": 2}).sample(problem, y, 6, seed=4)
    v_once = problem.violation(once.reshape(-1, problem.n), flat_y).reshape(len(y), 6)
    v_again = problem.violation(again.reshape(-1, problem.n), flat_y).reshape(len(y), 6)
    feasible = v_once < problem.settings.feasibility_tol
    assert feasible.any() and not feasible.all()  # the test needs both kinds
    np.testing.assert_array_equal(again[feasible], once[feasible])
    assert np.all(v_again <= v_once)
    changed = ~np.all(again == once, axis=2)
    assert changed.any() and not changed[feasible].any()
    assert (v_again < problem.settings.feasibility_tol).sum() > feasible.sum()
    lower, upper = problem.bounds()
    assert np.all((again >= lower) & (again <= upper))


def test_polish_moves_each_candidate_as_if_alone(problem):
    """Candidates that reach V = 0 leave the polished batch early; the others must move exactly
    as they would alone (Adam is elementwise), so a batch equals its rows polished one by one."""
    rng = np.random.default_rng(5)
    y = problem.sample_params(rng, 6)
    x = problem.clip(rng.uniform(*problem.bounds(), size=(6, problem.n)))
    settings = PolishSettings(steps=60, lr=0.05, backend="casadi")
    batch = polish(problem, x, y, settings)
    alone = np.vstack([polish(problem, x[i:i + 1], y[i:i + 1], settings) for i in range(6)])
    v = problem.violation(batch, y)
    assert (v == 0).any() and (v > 0).any()  # some leave early, some run every step
    np.testing.assert_array_equal(batch, alone)


def test_unset_sampler_steps_and_step_take_the_problems_tuned_values(problem):
    from bench.errors import ConfigError
    from generators.guided import DEFAULT_STEP

    tabletop = problem.tuned["guided"]
    guided = plugin_class("generator", "guided")
    tuned = guided().resolved(problem)
    assert (tuned.sampler, tuned.steps, tuned.guidance_step) == (
        tabletop["sampler"], tabletop["steps"], tabletop["guidance_step"])
    chosen = guided({"sampler": "ddim"}).resolved(problem)  # a set sampler keeps steps 50
    assert (chosen.sampler, chosen.steps) == ("ddim", 50)
    mine = guided({"steps": 7, "guidance_step": 0.2}).resolved(problem)
    assert (mine.sampler, mine.steps, mine.guidance_step) == (tabletop["sampler"], 7, 0.2)
    assert tuned.redraw == tabletop["redraw"] and chosen.redraw == 0
    assert guided({"redraw": 1}).resolved(problem).redraw == 1
    other = guided().resolved(create_problem("cartpole"))
    assert (other.sampler, other.steps, other.guidance_step, other.redraw) == (
        "ddim", 50, DEFAULT_STEP, 0)
    if tabletop["sampler"] == "dpm":
        with pytest.raises(ConfigError, match="cannot resample"):
            guided({"resample_interval": 3, "eta": 0.5}).resolved(problem)


def test_a_problem_declares_its_own_tuning_and_a_derived_generator_inherits_it():
    """Problem.tuned is the door for any problem, a third party's included: guided reads its
    keys under its own name (or the name of the generator class it derives from), never a
    list of problem names of its own."""
    cartpole = type(create_problem("cartpole"))
    mine = type("TunedCartPole", (cartpole,), {
        "name": "tuned_cartpole",
        "tuned": {"guided": {"sampler": "ddpm", "steps": 30, "guidance_step": 0.4,
                             "redraw": 1, "polish_steps": 7}}})()
    guided = plugin_class("generator", "guided")
    resolved = guided().resolved(mine)
    assert (resolved.sampler, resolved.steps, resolved.guidance_step, resolved.redraw) == (
        "ddpm", 30, 0.4, 1)
    assert resolved.polish_steps == 100  # not a key guided reads from a problem's tuning
    variant = type("MyGuided", (guided,), {"name": "my_guided"})
    assert variant().resolved(mine).steps == 30
    assert guided({"guidance_step": 0.05}).resolved(mine).guidance_step == 0.05


def test_small_batches_run_on_one_thread_and_the_count_is_restored():
    from generators.threads import SMALL_BATCH_ROWS, threads_for

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with threads_for(10):
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with threads_for(SMALL_BATCH_ROWS + 1):
            assert torch.get_num_threads() == 2
        with pytest.raises(RuntimeError), threads_for(SMALL_BATCH_ROWS + 1, threads=1):
            assert torch.get_num_threads() == 1
            raise RuntimeError
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
