"""What the network predicts (eps, x_0 or v): conversions, the hybrid loss, guidance and the
samplers against hand computations, and the prediction type recorded in checkpoints."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from bench import seeds
from bench.registry import create_problem
from generators.diffusion import checkpoint, losses
from generators.diffusion.networks import build_network
from generators.diffusion.normaliser import MinMaxNormaliser
from generators.diffusion.sampling import reverse_process
from generators.diffusion.schedule import NoiseSchedule, sampling_scheduler
from generators.diffusion.settings import DiffusionSettings, NetworkSettings, ScheduleSettings
from tests.conftest import REPO

TYPES = ["epsilon", "sample", "v_prediction"]
TINY = NetworkSettings(mlp_dims=(16, 16, 32), groups=4, time_dim=8, time_emb_dim=8,
                       cond_hidden=8, cond_emb_dim=8)


@pytest.fixture(scope="module")
def problem():
    return create_problem("tabletop", {"horizon": 10})


@pytest.fixture(scope="module")
def batch(problem):
    rng = np.random.default_rng(0)
    lower, upper = problem.bounds()
    x = rng.uniform(lower, upper, size=(12, problem.n))
    y = seeds.training_params(problem, 0, 12)
    return x, y, MinMaxNormaliser.fit(x, y)


def _abar(steps: int = 500) -> torch.Tensor:
    """alphabar_k of the cosine schedule (s = 0.008, betas clipped at 0.999), by hand."""
    f = np.cos((np.arange(steps + 1) / steps + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = np.minimum(1 - f[1:] / f[:-1], 0.999)
    return torch.as_tensor(np.cumprod(1 - betas), dtype=torch.float32)


@pytest.mark.parametrize("kind", TYPES)
def test_target_and_conversions_invert_each_other(kind):
    schedule = NoiseSchedule(ScheduleSettings(prediction_type=kind))
    gen = torch.Generator().manual_seed(0)
    x0, eps = torch.rand(6, 5, generator=gen) * 2 - 1, torch.randn(6, 5, generator=gen)
    t = torch.tensor([0, 3, 100, 250, 400, 480])
    x_t = schedule.q_sample(x0, t, eps)
    out = schedule.target(x0, eps, t)
    abar = _abar()[t, None]
    by_hand = {"epsilon": eps, "sample": x0, "v_prediction": abar.sqrt() * eps
               - (1 - abar).sqrt() * x0}[kind]
    torch.testing.assert_close(out, by_hand, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(schedule.predicted_x0(x_t, t, out), x0, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(schedule.to_epsilon(x_t, t, out), eps, rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(schedule.from_epsilon(x_t, t, eps), out, rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize("kind", TYPES)
def test_posterior_sample_is_the_ddpm_scheduler_step_for_each_type(kind):
    """x_{k-1} from the posterior mean given the predicted x_0 is diffusers' DDPM step for
    the same prediction type (no clipping, same noise); for eps it is also eq. (6)."""
    settings = ScheduleSettings(clip_sample=False, prediction_type=kind)
    schedule = NoiseSchedule(settings)
    scheduler = sampling_scheduler(settings, DiffusionSettings(sampler="ddpm", steps=None))
    x, out = torch.randn(6, 9), torch.randn(6, 9)
    for t in (0, 1, 7, 250, 499):
        steps = torch.full((6,), t)
        z = torch.randn(6, 9, generator=torch.Generator().manual_seed(t))
        ours = schedule.posterior_sample(x, steps, schedule.predicted_x0(x, steps, out), z)
        theirs = scheduler.step(out, t, x, generator=torch.Generator().manual_seed(t))
        # float32: at k = K an eps model's x_0 is 1 / sqrt(alphabar) ~ 1e4 times its input
        torch.testing.assert_close(ours, theirs.prev_sample, rtol=1e-3, atol=1e-3)
        if kind == "epsilon":
            torch.testing.assert_close(ours, schedule.reverse_step(x, steps, out, z),
                                       rtol=1e-3, atol=1e-3)


def _loss_inputs(problem, batch, kind):
    """A tiny network (torch seed 0), the batch as the loss sees it (normalised x_0 and y, raw
    y) and the schedule of ``kind``: what each hand computation below starts from."""
    x, y, norm = batch
    torch.manual_seed(0)
    network = build_network(TINY, problem.n, problem.k)
    x0 = torch.as_tensor(norm.normalise_x(x), dtype=torch.float32)
    yn = torch.as_tensor(norm.normalise_y(y), dtype=torch.float32)
    y_raw = torch.as_tensor(y, dtype=torch.float32)
    return network, x0, yn, y_raw, NoiseSchedule(ScheduleSettings(prediction_type=kind))


@pytest.mark.parametrize("kind", TYPES)
def test_hybrid_loss_for_each_prediction_type_equals_a_hand_computation(problem, batch, kind):
    x, y, norm = batch
    network, x0, yn, y_raw, schedule = _loss_inputs(problem, batch, kind)
    noise = losses.draw_noise(len(x), problem.n, 500, 0.25, torch.Generator().manual_seed(1),
                              torch.device("cpu"), k_max=300)
    noise.t[:3] = torch.tensor([0, 299, 300])
    noise.keep[:3] = True
    eligible = torch.nonzero(noise.keep & (noise.t < 300)).flatten()
    noise.scored, noise.scored_weight = eligible, len(eligible) / int(noise.keep.sum())
    mu = torch.rand(len(x)) + 0.5

    def violation(x_prev, rows):
        return problem.violation(norm.unnormalise_x(x_prev), y_raw[rows])

    terms = losses.hybrid_loss(network, schedule, x0, yn, noise, violation,
                               lambda rows, t: mu[rows], 0.3)

    # by hand: the cosine schedule, the target of each type, the posterior mean (Ho et al. eq. 7)
    abar = _abar()
    betas = 1 - abar / torch.cat([torch.ones(1), abar[:-1]])
    abar_prev = torch.cat([torch.ones(1), abar[:-1]])
    t = noise.t
    a, a_prev, beta = abar[t, None], abar_prev[t, None], betas[t, None]
    x_k = a.sqrt() * x0 + (1 - a).sqrt() * noise.eps
    out = network(x_k, t, yn * noise.keep[:, None])
    target = {"epsilon": noise.eps, "sample": x0,
              "v_prediction": a.sqrt() * noise.eps - (1 - a).sqrt() * x0}[kind]
    l_diff = ((out - target) ** 2).sum() / out.numel()
    x0_hat = {"epsilon": (x_k - (1 - a).sqrt() * out) / a.sqrt(), "sample": out,
              "v_prediction": a.sqrt() * x_k - (1 - a).sqrt() * out}[kind]
    mean = (a_prev.sqrt() * beta * x0_hat + (1 - beta).sqrt() * (1 - a_prev) * x_k) / (1 - a)
    sigma = (betas * (1 - abar_prev) / (1 - abar)).sqrt()
    sigma[0] = 0.0
    x_prev = (mean + sigma[t, None] * noise.z).clamp(-1, 1)
    lower, upper = (torch.as_tensor(v, dtype=torch.float32) for v in (norm.x_low, norm.x_high))
    values = problem.violation(lower + (x_prev + 1) / 2 * (upper - lower), y_raw)
    in_range = (noise.keep & (t + 1 <= 300)).float()
    by_hand = l_diff + 0.3 * (in_range * values / mu).sum() / noise.keep.sum()
    assert float(terms.diffusion) == pytest.approx(l_diff.item(), rel=1e-5)
    assert terms.total.item() == pytest.approx(by_hand.item(), rel=1e-3)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim", "dpm"])
@pytest.mark.parametrize("kind", ["sample", "v_prediction"])
def test_guidance_means_the_same_for_every_prediction_type(problem, batch, sampler, kind):
    """An x_0 (or v) network that outputs exactly what an eps network implies samples the same
    chain under guidance with rescale, for every sampler: guidance acts on the implied noise."""
    _, y, norm = batch
    torch.manual_seed(0)
    eps_net = build_network(TINY, problem.n, problem.k).eval()
    steps = 50
    abar = NoiseSchedule(ScheduleSettings(num_train_timesteps=steps)).alphas_cumprod

    def converted(x, k, c):
        a = abar[k][:, None]
        eps = eps_net(x, k, c)
        x0 = (x - (1 - a).sqrt() * eps) / a.sqrt()
        return x0 if kind == "sample" else a.sqrt() * eps - (1 - a).sqrt() * x0

    yt = torch.as_tensor(norm.normalise_y(y[:4]), dtype=torch.float32)
    sampling = DiffusionSettings(sampler=sampler, steps=10, guidance_weight=2.0,
                                 guidance_rescale=0.7, eta=0.5)
    reference = reverse_process(eps_net, yt, problem.n,
                                ScheduleSettings(num_train_timesteps=steps,
                                                 prediction_type="epsilon"), sampling,
                                torch.Generator().manual_seed(5))
    got = reverse_process(converted, yt, problem.n,
                          ScheduleSettings(num_train_timesteps=steps, prediction_type=kind),
                          sampling, torch.Generator().manual_seed(5))
    torch.testing.assert_close(got, reference, rtol=0, atol=2e-3)


def test_a_format_1_checkpoint_reads_as_an_epsilon_model():
    path = REPO / "tests" / "expected" / "e2e-tabletop-ddpm.safetensors"
    assert json.loads(path.with_suffix(".json").read_text())["format_version"] == 1
    meta = checkpoint.read_meta(path)
    assert meta.schedule.prediction_type == "epsilon"
    checkpoint.read(path)  # its tensors still match their checksum


def _tiny_checkpoint(problem, batch, tmp_path, kind: str):
    from generators.ddpm import DDPMGenerator

    x, y, _ = batch
    from bench.dataset import Dataset

    dataset = Dataset(meta=None, x=x, y=y, problem_index=np.arange(len(x)),
                           objective=x[:, 0], solve_time_s=np.zeros(len(x)))
    settings = DDPMGenerator.train_settings({
        "network": TINY.model_dump(), "schedule": {"prediction_type": kind}, "epochs": 1,
        "batch_size": 8, "device": "cpu", "held_out_problems": 2, "held_out_samples": 2,
        "held_out_steps": 3})
    generator = DDPMGenerator()
    generator.train(problem, _Fingerprinted(dataset), settings, tmp_path / "run")
    return tmp_path / "run" / "best.safetensors"


class _Fingerprinted:
    """A Dataset stand-in with a fixed fingerprint (no metadata needed)."""

    def __init__(self, dataset):
        self.x, self.y = dataset.x, dataset.y
        self.fingerprint = "test"


def test_a_checkpoint_records_its_type_and_sampling_refuses_a_mismatch(problem, batch,
                                                                       tmp_path):
    from bench.errors import BenchError
    from generators.ddpm import DDPMGenerator

    path = _tiny_checkpoint(problem, batch, tmp_path, "sample")
    meta = checkpoint.read_meta(path)
    assert meta.schedule.prediction_type == "sample" and meta.format_version == 2
    assert meta.history and meta.history[-1].held_out is not None
    _, y, _ = batch
    ok = DDPMGenerator({"checkpoint": str(path), "prediction_type": "sample", "steps": 3})
    assert ok.sample(problem, y[:2], 2, seed=0).shape == (2, 2, problem.n)
    wrong = DDPMGenerator({"checkpoint": str(path), "prediction_type": "epsilon", "steps": 3})
    with pytest.raises(BenchError) as err:
        wrong.sample(problem, y[:2], 2, seed=0)
    assert "predicts sample" in str(err.value) and "\n" not in str(err.value)


def test_metadata_edited_by_hand_is_refused(problem, batch, tmp_path):
    path = _tiny_checkpoint(problem, batch, tmp_path, "epsilon")
    file = path.with_suffix(".json")
    meta = json.loads(file.read_text())
    meta["schedule"]["prediction_type"] = "sample"
    file.write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="checksum"):
        checkpoint.read_meta(path)


def test_a_checkpoint_from_before_a_new_setting_still_loads(problem, batch, tmp_path):
    """Written by a version without a setting this one has (its JSON lacks the key, its
    checksum covers what it wrote): it loads, with the setting at its default. Adding
    network.condition_at_input once made every shipped checkpoint read as edited by hand,
    because the checksum was taken over the metadata as this version re-writes it."""
    import hashlib

    path = _tiny_checkpoint(problem, batch, tmp_path, "sample")
    file = path.with_suffix(".json")
    meta = json.loads(file.read_text())
    del meta["network"]["condition_at_input"]
    del meta["training"]["augment"]
    content = {k: v for k, v in meta.items() if k not in ("weights_sha256", "meta_sha256")}
    meta["meta_sha256"] = hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()
    file.write_text(json.dumps(meta))
    loaded = checkpoint.read_meta(path)
    assert loaded.network.condition_at_input is False
    checkpoint.read(path)


@pytest.mark.parametrize("kind", ["sample", "v_prediction"])
def test_state_term_equals_a_hand_computation(problem, batch, kind):
    """L_diff + w * mean(((p(x^_0) - p(x_0)) / sigma)^2): tabletop's states are the positions
    p_j = (5, 5) + dt * sum_{i <= j} u^i (a single integrator, exact under RK4), by hand."""
    x, y, norm = batch
    network, x0, yn, y_raw, schedule = _loss_inputs(problem, batch, kind)
    noise = losses.draw_noise(len(x), problem.n, 500, 0.25, torch.Generator().manual_seed(1),
                              torch.device("cpu"))
    sigma = torch.tensor([2.0, 0.5])

    def states(xn):
        return problem.rollout(norm.unnormalise_x(xn), y_raw) / sigma

    plain = losses.vanilla_loss(network, schedule, x0, yn, noise)
    terms = losses.vanilla_loss(network, schedule, x0, yn, noise, states=states,
                                state_weight=0.7)
    assert plain.state is None and terms.state is not None

    def positions(xn):
        lower, upper = (torch.as_tensor(v, dtype=torch.float32) for v in (norm.x_low, norm.x_high))
        raw = lower + (xn + 1) / 2 * (upper - lower)
        u = raw[:, 1:].reshape(len(raw), problem.horizon, 2)
        steps = torch.cumsum(u * (raw[:, :1, None] / problem.horizon), dim=1)
        return torch.cat([torch.zeros(len(raw), 1, 2), steps], dim=1) + 5.0

    abar = _abar()[noise.t, None]
    x_k = abar.sqrt() * x0 + (1 - abar).sqrt() * noise.eps
    out = network(x_k, noise.t, yn * noise.keep[:, None])
    x0_hat = (out if kind == "sample" else abar.sqrt() * x_k - (1 - abar).sqrt() * out)
    gap = (positions(x0_hat.clamp(-1, 1)) - positions(x0)) / sigma
    by_hand = plain.total + 0.7 * gap.pow(2).mean()
    assert terms.state.item() == pytest.approx(gap.pow(2).mean().item(), rel=1e-3)
    assert terms.total.item() == pytest.approx(by_hand.item(), rel=1e-3)
    terms.total.backward()  # the term reaches the network's weights
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in network.parameters())


@pytest.mark.parametrize("kind", TYPES)
def test_violation_on_the_predicted_x0_equals_a_hand_computation(problem, batch, kind):
    """violation_on=predicted_x0: L_diff + lambda |E|/|C| mean_{E} V(x^_0), no mu_GT."""
    x, y, norm = batch
    network, x0, yn, y_raw, schedule = _loss_inputs(problem, batch, kind)
    noise = losses.draw_noise(len(x), problem.n, 500, 0.25, torch.Generator().manual_seed(2),
                              torch.device("cpu"), k_max=300)

    def violation(xs, rows):
        return problem.violation(norm.unnormalise_x(xs), y_raw[rows])

    terms = losses.hybrid_loss(network, schedule, x0, yn, noise, violation,
                               lambda rows, t: torch.full((len(rows),), 1e9), 0.3,
                               on="predicted_x0")
    a = _abar()[noise.t, None]
    x_k = a.sqrt() * x0 + (1 - a).sqrt() * noise.eps
    out = network(x_k, noise.t, yn * noise.keep[:, None])
    x0_hat = {"epsilon": (x_k - (1 - a).sqrt() * out) / a.sqrt(), "sample": out,
              "v_prediction": a.sqrt() * x_k - (1 - a).sqrt() * out}[kind].clamp(-1, 1)
    lower, upper = (torch.as_tensor(v, dtype=torch.float32) for v in (norm.x_low, norm.x_high))
    values = problem.violation(lower + (x0_hat + 1) / 2 * (upper - lower), y_raw)
    in_range = (noise.keep & (noise.t + 1 <= 300)).float()
    assert in_range.sum() > 0 and (values * in_range).sum() > 0
    by_hand = terms.diffusion + 0.3 * (in_range * values).sum() / noise.keep.sum()
    assert terms.total.item() == pytest.approx(by_hand.item(), rel=1e-3)
