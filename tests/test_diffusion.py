"""The diffusion pieces against the paper's formulas: schedule, eq. (6), guidance, the hybrid
loss (eqs. 7-9) and mu_GT (eq. 8), each on small real inputs with a hand computation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bench import seeds
from bench.errors import BenchError
from bench.registry import create_problem
from generators.diffusion import losses
from generators.diffusion.guidance import guided_noise
from generators.diffusion.mu_gt import MuGTTable, estimate, k_grid
from generators.diffusion.networks import build_network
from generators.diffusion.normaliser import MinMaxNormaliser
from generators.diffusion.sampling import reverse_process
from generators.diffusion.schedule import NoiseSchedule, sampling_scheduler
from generators.diffusion.settings import DiffusionSettings, NetworkSettings, ScheduleSettings

TINY = NetworkSettings(mlp_dims=(16, 16, 32), groups=4, time_dim=8, time_emb_dim=8,
                       cond_hidden=8, cond_emb_dim=8)


@pytest.fixture(scope="module")
def problem():
    return create_problem("tabletop", {"horizon": 10})


@pytest.fixture(scope="module")
def batch(problem):
    """x uniform in the box (float64, problem units), y from the training stream."""
    rng = np.random.default_rng(0)
    lower, upper = problem.bounds()
    x = rng.uniform(lower, upper, size=(12, problem.n))
    y = seeds.training_params(problem, 0, 12)
    return x, y, MinMaxNormaliser.fit(x, y)


def _network(problem, seed: int = 0):
    torch.manual_seed(seed)
    return build_network(TINY, problem.n, problem.k)


def _cosine_betas(steps: int, s: float = 0.008) -> np.ndarray:
    """The cosine schedule of Nichol and Dhariwal, betas clipped at 0.999, by hand."""
    f = np.cos((np.arange(steps + 1) / steps + s) / (1 + s) * math.pi / 2) ** 2
    return np.minimum(1 - f[1:] / f[:-1], 0.999)


def test_schedule_is_the_authors_cosine_schedule():
    schedule = NoiseSchedule(ScheduleSettings())
    expected = _cosine_betas(500)
    assert schedule.num_steps == 500
    np.testing.assert_allclose(schedule.betas.numpy(), expected, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(schedule.alphas_cumprod.numpy(), np.cumprod(1 - expected),
                               rtol=1e-4, atol=1e-7)


def test_normaliser_maps_data_to_the_model_ranges(batch):
    x, y, norm = batch
    xn, yn = norm.normalise_x(x), norm.normalise_y(y)
    assert xn.min() == pytest.approx(-1) and xn.max() == pytest.approx(1)
    assert yn.min() >= -1e-12 and yn.max() <= 1 + 1e-12
    np.testing.assert_allclose(norm.unnormalise_x(xn), x, atol=1e-9)
    constant = MinMaxNormaliser.fit(np.full((3, 2), 4.0), np.zeros((3, 1)))
    np.testing.assert_allclose(constant.normalise_x(np.full((1, 2), 4.0)), 0.0, atol=1e-8)
    np.testing.assert_allclose(constant.unnormalise_x(np.array([[-1.0, 1.0]])), 4.0, atol=1e-5)


@pytest.mark.parametrize("kind", ["mlp", "unet1d"])
def test_networks_predict_noise_of_the_input_shape(problem, kind):
    settings = (TINY if kind == "mlp" else NetworkSettings(
        kind="unet1d", unet_dim=8, unet_mults=(1, 2, 2), groups=4, time_dim=8,
        time_emb_dim=8, cond_hidden=8, cond_emb_dim=8))
    network = build_network(settings, problem.n, problem.k)  # n = 21: odd, padded to 24
    x = torch.randn(5, problem.n)
    eps = network(x, torch.arange(5), torch.rand(5, problem.k))
    assert eps.shape == (5, problem.n)
    eps.sum().backward()
    assert all(p.grad is not None for p in network.parameters())


def test_guidance_weight_zero_is_the_conditional_model():
    cond, uncond = torch.randn(4, 7), torch.randn(4, 7)
    assert torch.equal(guided_noise(cond, uncond, 0.0, 0.7), cond)
    # The paper's form: (w + 1) cond - w uncond; the authors' null + s (cond - null), s = w + 1.
    torch.testing.assert_close(guided_noise(cond, uncond, 4.0, 0.0),
                               uncond + 5.0 * (cond - uncond))
    rescaled = guided_noise(cond, uncond, 4.0, 1.0)
    torch.testing.assert_close(rescaled.std(dim=1), cond.std(dim=1))


def test_sampling_with_weight_zero_equals_the_conditional_chain(problem, batch):
    """The whole reverse process at w = 0 is the conditional model's chain, whatever the null
    prediction; a nonzero w is not (so the check can fail)."""
    _, y, norm = batch
    network = _network(problem).eval()
    yt = torch.as_tensor(norm.normalise_y(y[:3]), dtype=torch.float32)
    schedule = ScheduleSettings(num_train_timesteps=50, prediction_type="epsilon")
    settings = DiffusionSettings(sampler="ddpm", steps=None, guidance_weight=0.0)
    got = reverse_process(network, yt, problem.n, schedule, settings,
                          torch.Generator().manual_seed(3))
    scheduler = sampling_scheduler(schedule, settings)
    generator = torch.Generator().manual_seed(3)
    x = torch.randn((3, problem.n), generator=generator)
    with torch.no_grad():
        for t in scheduler.timesteps:
            eps = network(x, torch.full((3,), int(t)), yt)
            x = scheduler.step(eps, t, x, generator=generator).prev_sample
    torch.testing.assert_close(got, x.clamp(-1, 1), rtol=0, atol=1e-6)
    guided = reverse_process(network, yt, problem.n, schedule,
                             settings.model_copy(update={"guidance_weight": 2.0}),
                             torch.Generator().manual_seed(3))
    assert not torch.allclose(guided, got)


def test_eq6_one_step_sample_is_the_ddpm_scheduler_step():
    """Our differentiable reverse step (eq. 6) is diffusers' DDPM step without clipping, with
    the same noise: the training loss and the sampler share one schedule."""
    settings = ScheduleSettings(clip_sample=False, prediction_type="epsilon")
    schedule = NoiseSchedule(settings)
    scheduler = sampling_scheduler(settings, DiffusionSettings(sampler="ddpm", steps=None))
    x, eps = torch.randn(6, 9), torch.randn(6, 9)
    for t in (0, 1, 7, 250, 499):
        steps = torch.full((6,), t)
        z = torch.randn(6, 9, generator=torch.Generator().manual_seed(t))
        ours = schedule.reverse_step(x, steps, eps, z)
        theirs = scheduler.step(eps, t, x, generator=torch.Generator().manual_seed(t))
        torch.testing.assert_close(ours, theirs.prev_sample, rtol=1e-4, atol=1e-4)


def test_ddim_with_eta_one_and_all_steps_is_ddpm():
    """DDIM with eta = 1 over all K steps has DDPM's posterior variance and mean: fed the same
    noise, the two chains (x_0 clamped at every step) agree to rounding."""
    settings = ScheduleSettings(num_train_timesteps=100, prediction_type="epsilon")
    ddpm = sampling_scheduler(settings, DiffusionSettings(sampler="ddpm", steps=None))
    ddim = sampling_scheduler(settings, DiffusionSettings(sampler="ddim", steps=None, eta=1.0))
    assert torch.equal(ddpm.timesteps, ddim.timesteps)
    for t in (1, 50, 99):
        posterior = ddpm._get_variance(t)
        assert float(ddim._get_variance(t, t - 1)) == pytest.approx(float(posterior), rel=1e-5)
    weights = torch.randn(8, 8) / 3
    x_ddpm = x_ddim = torch.randn(4, 8, generator=torch.Generator().manual_seed(0))
    for t in ddpm.timesteps:
        seed = 1000 + int(t)
        x_ddpm = ddpm.step(torch.tanh(x_ddpm @ weights), t, x_ddpm,
                           generator=torch.Generator().manual_seed(seed)).prev_sample
        z = torch.randn(4, 8, generator=torch.Generator().manual_seed(seed))
        x_ddim = ddim.step(torch.tanh(x_ddim @ weights), t, x_ddim, eta=1.0,
                           use_clipped_model_output=True, variance_noise=z).prev_sample
    torch.testing.assert_close(x_ddim, x_ddpm, rtol=1e-3, atol=1e-3)


def test_hybrid_loss_equals_a_hand_computation(problem, batch):
    x, y, norm = batch
    network = _network(problem)
    x0 = torch.as_tensor(norm.normalise_x(x), dtype=torch.float32)
    yn = torch.as_tensor(norm.normalise_y(y), dtype=torch.float32)
    y_raw = torch.as_tensor(y, dtype=torch.float32)
    schedule = NoiseSchedule(ScheduleSettings(prediction_type="epsilon"))
    noise = losses.draw_noise(len(x), problem.n, 500, 0.25, torch.Generator().manual_seed(1),
                              torch.device("cpu"), k_max=300)
    noise.t[:3] = torch.tensor([0, 299, 300])  # k = 1 (no noise), k = K_max, k = K_max + 1
    noise.keep[:3] = True
    eligible = torch.nonzero(noise.keep & (noise.t < 300)).flatten()
    noise.scored, noise.scored_weight = eligible, len(eligible) / int(noise.keep.sum())
    mu = torch.rand(len(x)) + 0.5
    lam = 0.3

    def violation(x_prev, rows):
        return problem.violation(norm.unnormalise_x(x_prev), y_raw[rows])

    terms = losses.hybrid_loss(network, schedule, x0, yn, noise, violation,
                               lambda rows, t: mu[rows], lam)

    betas = torch.as_tensor(_cosine_betas(500), dtype=torch.float32)
    abar = torch.cumprod(1 - betas, 0)
    abar_prev = torch.cat([torch.ones(1), abar[:-1]])
    t = noise.t
    x_k = abar[t, None].sqrt() * x0 + (1 - abar[t, None]).sqrt() * noise.eps
    eps_pred = network(x_k, t, yn * noise.keep[:, None])
    l_diff = ((eps_pred - noise.eps) ** 2).sum() / eps_pred.numel()
    sigma = (betas * (1 - abar_prev) / (1 - abar)).sqrt()
    sigma[0] = 0.0
    beta = betas[t, None]
    mean = (x_k - beta / (1 - abar[t, None]).sqrt() * eps_pred) / (1 - beta).sqrt()
    x_prev = (mean + sigma[t, None] * noise.z).clamp(-1, 1)
    lower, upper = (torch.as_tensor(v, dtype=torch.float32) for v in (norm.x_low, norm.x_high))
    values = problem.violation(lower + (x_prev + 1) / 2 * (upper - lower), y_raw)
    in_range = (noise.keep & (t + 1 <= 300)).float()
    by_hand = l_diff + lam * (in_range * values / mu).sum() / noise.keep.sum()
    assert float(terms.diffusion) == pytest.approx(l_diff.item(), rel=1e-5)
    assert terms.total.item() == pytest.approx(by_hand.item(), rel=1e-4)
    assert len(eligible) < len(x)  # the k <= K_max and dropout masks both bite
    terms.total.backward()
    with_v = [p.grad.clone() for p in network.parameters()]
    network.zero_grad()
    losses.hybrid_loss(network, schedule, x0, yn, noise, violation,
                       lambda rows, t: mu[rows], 0.0).total.backward()
    assert any(not torch.allclose(a, p.grad) for a, p in zip(with_v, network.parameters(),
                                                             strict=True))


def test_mu_gt_matches_brute_force_monte_carlo(problem, batch):
    x, y, norm = batch
    x0 = torch.as_tensor(norm.normalise_x(x[:4]), dtype=torch.float32)
    y_raw = torch.as_tensor(y[:4], dtype=torch.float32)
    schedule = NoiseSchedule(ScheduleSettings())

    def score(x_prev, y_rows):
        return problem.violation(norm.unnormalise_x(x_prev), y_rows)

    draws = 64
    for t in (40, 200, 480):
        steps = torch.full((4,), t)
        got = estimate(schedule, score, x0, y_raw, steps, draws, torch.Generator().manual_seed(t))
        abar = float(np.prod(1 - _cosine_betas(500)[:t]))  # alphabar_{k-1}, k = t + 1
        for i in range(4):
            eps = torch.randn(4000, problem.n, generator=torch.Generator().manual_seed(99 + i))
            samples = (math.sqrt(abar) * x0[i] + math.sqrt(1 - abar) * eps).clamp(-1, 1)
            v = score(samples, y_raw[i].expand(4000, -1))
            standard_error = float(v.std()) / math.sqrt(draws)
            assert abs(float(got[i]) - float(v.mean())) < 4 * standard_error + 1e-6


def test_mu_gt_table_interpolates_in_k_and_starts_at_v_of_x0(problem, batch):
    x, y, norm = batch
    x0 = torch.as_tensor(norm.normalise_x(x[:3]), dtype=torch.float32)
    y_raw = torch.as_tensor(y[:3], dtype=torch.float32)
    schedule = NoiseSchedule(ScheduleSettings())

    def score(x_prev, y_rows):
        return problem.violation(norm.unnormalise_x(x_prev), y_rows)

    table = MuGTTable.compute(schedule, score, x0, y_raw, k_max=500, points=6, draws=8,
                              floor=1e-3, generator=torch.Generator().manual_seed(0))
    assert table.grid.tolist() == k_grid(500, 6).tolist() and table.grid[0] == 0
    # k = 1: x_{k-1} is x_0 itself, so mu_GT is V(x_0) exactly.
    torch.testing.assert_close(table.values[:, 0], score(x0.clamp(-1, 1), y_raw))
    rows = torch.arange(3)
    g1, g2 = int(table.grid[2]), int(table.grid[3])
    torch.testing.assert_close(table(rows, torch.full((3,), g1)),
                               table.values[:, 2].clamp_min(1e-3))
    middle = table(rows, torch.full((3,), g1 + (g2 - g1) / 2).round().long())
    w = (round(g1 + (g2 - g1) / 2) - g1) / (g2 - g1)
    torch.testing.assert_close(middle, ((1 - w) * table.values[:, 2] + w * table.values[:, 3])
                               .clamp_min(1e-3))
    floored = MuGTTable(table.grid, torch.zeros_like(table.values), floor=0.05)
    assert torch.all(floored(rows, torch.zeros(3, dtype=torch.long)) == 0.05)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim", "dpm"])
def test_every_sampler_runs_the_requested_steps_and_stays_in_range(problem, batch, sampler):
    _, y, norm = batch
    network = _network(problem).eval()
    calls = []

    def counted(x, k, c):
        calls.append(len(x))
        return network(x, k, c)

    settings = DiffusionSettings(sampler=sampler, steps=12, guidance_weight=4.0)
    yt = torch.as_tensor(norm.normalise_y(y[:4]), dtype=torch.float32)
    x = reverse_process(counted, yt, problem.n, ScheduleSettings(), settings,
                        torch.Generator().manual_seed(0))
    assert x.shape == (4, problem.n) and torch.isfinite(x).all() and x.abs().max() <= 1
    assert calls == [8] * 12  # one forward pass of cond and null rows per step
    with pytest.raises(BenchError, match="exceeds"):
        sampling_scheduler(ScheduleSettings(), settings.model_copy(update={"steps": 501}))


@pytest.mark.parametrize("sampler", ["ddpm", "ddim", "dpm"])
def test_a_reused_scheduler_steps_as_a_new_one_to_the_last_bit(problem, batch, sampler):
    """The reverse process keeps one scheduler per thread and setting; a draw after another
    (a different batch size in between, so a stale state would show) equals a draw with a
    scheduler built for it."""
    from generators.diffusion import sampling, schedule

    _, y, norm = batch
    network = _network(problem).eval()
    settings = DiffusionSettings(sampler=sampler, steps=6, guidance_weight=2.0,
                                 eta=0.5 if sampler == "ddim" else 0.0)
    yt = torch.as_tensor(norm.normalise_y(y[:4]), dtype=torch.float32)

    def draw(rows: int) -> torch.Tensor:
        return reverse_process(network, yt[:rows], problem.n, ScheduleSettings(), settings,
                               torch.Generator().manual_seed(rows))

    first, _, again = draw(4), draw(2), draw(4)
    built = []
    original = sampling.reused_sampling_scheduler

    def fresh(*args, **kwargs):
        built.append(schedule.sampling_scheduler(*args, **kwargs))
        return built[-1]

    sampling.reused_sampling_scheduler = fresh
    try:
        new = draw(4)
    finally:
        sampling.reused_sampling_scheduler = original
    assert len(built) == 1
    assert torch.equal(first, new) and torch.equal(again, new)


@pytest.mark.parametrize("at_input", [False, True])
def test_condition_at_input_feeds_y_to_the_first_layer(at_input):
    """With the FiLM layers silenced, the output depends on y exactly when y enters the input."""
    settings = TINY.model_copy(update={"condition_at_input": at_input})
    torch.manual_seed(0)
    net = build_network(settings, 12, 5)
    assert net.inp.in_features == 12 + (5 if at_input else 0)
    with torch.no_grad():
        for block in [*net.down, net.mid, *net.up]:
            block.film[1].weight.zero_()
            block.film[1].bias.zero_()
    x, k = torch.randn(4, 12), torch.full((4,), 7)
    a, b = net(x, k, torch.zeros(4, 5)), net(x, k, torch.ones(4, 5))
    assert (not torch.allclose(a, b)) == at_input


def test_condition_at_input_is_refused_for_the_convolutional_network():
    with pytest.raises(ValueError, match="condition_at_input is for kind=mlp only"):
        NetworkSettings(kind="unet1d", condition_at_input=True)


def test_the_mu_gt_figures_schedule_is_the_models_default_bit_for_bit():
    """mu_GT's alphabar is computed without importing diffusers (3 s of every plotting
    process); it must be what NoiseSchedule takes from diffusers' DDPMScheduler."""
    from generators.diffusion.figures import default_alphas_cumprod
    from generators.diffusion.schedule import NoiseSchedule
    from generators.diffusion.settings import ScheduleSettings

    ours = default_alphas_cumprod()
    theirs = NoiseSchedule(ScheduleSettings()).alphas_cumprod.double().numpy()
    assert ours.dtype == theirs.dtype and np.array_equal(ours, theirs)
