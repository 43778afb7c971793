"""Generators as the runner uses them: the sample contract, a real training run of the diffusion
generators on a tiny IPOPT dataset, checkpoints (save/load, refusals, corruption), resume."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from bench import seeds
from bench.dataset import METADATA, load_dataset
from bench.errors import BenchError
from bench.registry import create_problem, plugin_class
from bench.running import data
from bench.running.execution import ExecutionSettings

SMALL = {"horizon": 10}
# The default (shipped) network on a short run: 300 real optimiser steps in a few seconds.
# augment off: these runs fit 6 problems in 300 epochs, and their 48 mirror images each would
# need a longer run than a test has (augmentation is tested in tests/test_symmetry.py, and the
# default recipe, augment included, in tests/test_learning.py).
RUN = {"epochs": 300, "batch_size": 16, "lr": 1e-3, "checkpoint_every": 100, "device": "cpu",
       "augment": False}
TINY_NET = {"mlp_dims": [32, 32, 64], "groups": 4, "time_dim": 16, "time_emb_dim": 16,
            "cond_hidden": 16, "cond_emb_dim": 16}
FAST = {"sampler": "ddim", "steps": 25, "device": "cpu"}


def tiny_dataset_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real dataset: 6 tabletop problems (horizon 10) x 4 uniform starts solved by IPOPT,
    made once per test session and shared by the diffusion test files."""
    out = tmp_path_factory.getbasetemp() / "tiny-tabletop-dataset"
    if not (out / METADATA).exists() or not data.read_meta(out).complete:
        shutil.rmtree(out, ignore_errors=True)
        problem = create_problem("tabletop", SMALL)
        refiner = plugin_class("refiner", "ipopt")()
        spec = data.GenerationSpec(
            problem="tabletop", problem_settings=problem.settings.model_dump(mode="json"),
            refiner="ipopt", refiner_settings=refiner.settings.model_dump(mode="json"), seed=0,
            problems=6, starts=4, problems_per_shard=6)
        data.generate(spec, out, ExecutionSettings(workers=1))
    return out


@pytest.fixture(scope="module")
def problem():
    return create_problem("tabletop", SMALL)


@pytest.fixture(scope="module")
def dataset(problem, tmp_path_factory):
    ds = load_dataset(tiny_dataset_dir(tmp_path_factory), problem)
    assert len(ds.x) >= 8, "IPOPT should solve most tiny tabletop starts"
    return ds


@pytest.fixture(scope="module")
def trained(problem, dataset, tmp_path_factory):
    """A ddpm generator after a real training run, with what its progress bar saw."""
    generator = plugin_class("generator", "ddpm")(FAST)
    events = []
    out = tmp_path_factory.mktemp("ddpm-run")
    summary = generator.train(problem, dataset, generator.train_settings(RUN), out,
                              on_progress=events.append)
    return generator, summary.checkpoint, events


# ---- the contract every generator keeps -----------------------------------------------------
@pytest.mark.parametrize("name", ["uniform", "ddpm", "constrained"])
def test_generators_are_registered_with_settings(name):
    cls = plugin_class("generator", name)
    generator = cls()
    assert generator.name == name and cls.description
    if name != "uniform":
        assert generator.settings.checkpoint is None
        assert set(type(generator.settings).model_fields) >= {
            "checkpoint", "sampler", "steps", "guidance_weight", "guidance_rescale",
            "batch_size"}


def test_importing_the_diffusion_generators_loads_neither_torch_nor_diffusers():
    code = ("import sys, generators.ddpm, generators.constrained; "
            "print('diffusers' in sys.modules, 'generators.diffusion.model' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == ["False", "False"]


def test_unknown_setting_is_one_clear_error():
    with pytest.raises(BenchError, match="sampler"):
        plugin_class("generator", "ddpm")({"sampler": "euler"})
    with pytest.raises(BenchError, match="k_max"):
        plugin_class("generator", "constrained").train_settings({"k_max": 501})


def test_without_a_checkpoint_ready_names_the_training_command(problem, monkeypatch, tmp_path):
    import generators.ddpm

    monkeypatch.setattr(generators.ddpm, "shipped_checkpoint",
                        lambda problem, name: tmp_path / f"{problem.name}-{name}.safetensors")
    reason = plugin_class("generator", "constrained")().ready(problem)
    assert reason.startswith("no checkpoint for tabletop")
    assert "bench train --problem tabletop --generator constrained --data" in reason
    assert "\n" not in reason
    with pytest.raises(BenchError, match="no checkpoint for tabletop"):
        plugin_class("generator", "constrained")().sample(problem, np.zeros((1, problem.k)), 1, 0)


# ---- training ---------------------------------------------------------------------------
def test_training_loss_decreases(trained):
    _, best, events = trained
    steps = [e for e in events if e.phase == "step"]
    first = [e.l_diff for e in steps if e.epoch == 1][-1]
    last = [e.l_diff for e in steps if e.epoch == steps[-1].epoch][-1]
    assert len(steps) >= 200
    assert last < 0.6 * first
    validation = [e.val_loss for e in events if e.phase == "epoch"]
    assert len(validation) == 3 and validation[-1] < first
    assert best.name == "best.safetensors" and best.is_file()
    # the bar's "kept val loss" is the kept (here: the last) checkpoint's validation loss,
    # not its selection score (minus the step under select_best_by=last)
    epochs = [e for e in events if e.phase == "epoch"]
    assert [e.best_val_loss for e in epochs] == [e.val_loss for e in epochs]
    generator = trained[0]
    assert f"kept val loss {epochs[-1].val_loss:.4g}" in generator.progress(epochs[-1]).text


def test_trained_ddpm_beats_uniform_on_its_training_problems(problem, dataset, trained):
    generator, _, _ = trained
    y = np.unique(dataset.y, axis=0)
    x = generator.sample(problem, y, 8, seed=0)
    assert x.shape == (len(y), 8, problem.n) and x.dtype == np.float64
    lower, upper = problem.bounds()
    assert np.all(x >= lower) and np.all(x <= upper)
    flat_y = np.repeat(y, 8, axis=0)
    v_model = problem.violation(x.reshape(-1, problem.n), flat_y)
    uniform = plugin_class("generator", "uniform")().sample(problem, y, 8, seed=0)
    v_uniform = problem.violation(uniform.reshape(-1, problem.n), flat_y)
    assert v_model.mean() < 0.75 * v_uniform.mean()


def test_sampling_is_seeded_and_batched(problem, dataset, trained):
    generator, _, _ = trained
    y = dataset.y[:3]
    first = generator.sample(problem, y, 4, seed=5)
    np.testing.assert_array_equal(first, generator.sample(problem, y, 4, seed=5))
    assert not np.allclose(first, generator.sample(problem, y, 4, seed=6))
    small_batches = plugin_class("generator", "ddpm")({**FAST, "batch_size": 5})
    small_batches.use_checkpoint(generator.settings.checkpoint or trained[1], problem)
    assert small_batches.sample(problem, y, 4, seed=5).shape == first.shape


# ---- checkpoints ------------------------------------------------------------------------
def test_save_then_load_gives_identical_samples(problem, dataset, trained, tmp_path):
    generator, _, _ = trained
    path = tmp_path / "saved.safetensors"
    generator.save(problem, path)
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["problem"] == "tabletop" and meta["problem_settings"]["horizon"] == 10
    assert meta["normaliser"]["x_low"] and meta["dataset_fingerprint"] == dataset.fingerprint
    assert {"torch", "trajbench", "diffusers"} <= set(meta["versions"])
    reloaded = plugin_class("generator", "ddpm")({**FAST, "checkpoint": str(path)})
    assert reloaded.ready(problem) is None
    y = dataset.y[:2]
    np.testing.assert_array_equal(reloaded.sample(problem, y, 3, seed=1),
                                  generator.sample(problem, y, 3, seed=1))


def test_checkpoint_for_another_problem_or_horizon_is_refused(trained):
    _, best, _ = trained
    cases = [(create_problem("tabletop", {"horizon": 12}), "ddpm", "horizon=10 (here 12)"),
             (create_problem("twocar", {"horizon": 10}), "ddpm", "trained for 'tabletop'"),
             (create_problem("tabletop", SMALL), "constrained", "by generator 'ddpm'")]
    for problem, name, message in cases:
        generator = plugin_class("generator", name)({"checkpoint": str(best)})
        reason = generator.ready(problem)
        assert reason is not None and message in reason and "\n" not in reason
        with pytest.raises(BenchError, match="does not fit"):
            generator.sample(problem, np.zeros((1, problem.k)), 1, seed=0)


def test_corrupt_checkpoint_is_one_clear_error(problem, trained, tmp_path):
    _, best, _ = trained
    weights = tmp_path / "c.safetensors"
    for damage in ("flip", "truncate", "json"):
        shutil.copy(best, weights)
        shutil.copy(best.with_suffix(".json"), weights.with_suffix(".json"))
        if damage == "flip":
            raw = bytearray(weights.read_bytes())
            raw[-10] ^= 0xFF
            weights.write_bytes(bytes(raw))
        elif damage == "truncate":
            weights.write_bytes(weights.read_bytes()[:1000])
        else:
            weights.with_suffix(".json").write_text("{not json")
        reason = plugin_class("generator", "ddpm")({"checkpoint": str(weights)}).ready(problem)
        assert reason is not None and "corrupt" in reason and "\n" not in reason, damage


def test_shipped_checkpoint_is_used_when_it_fits(problem, trained, monkeypatch, tmp_path):
    import generators.ddpm

    _, best, _ = trained
    shutil.copy(best, tmp_path / "tabletop-ddpm.safetensors")
    shutil.copy(best.with_suffix(".json"), tmp_path / "tabletop-ddpm.json")
    monkeypatch.setattr(generators.ddpm, "shipped_checkpoint",
                        lambda problem, name: tmp_path / f"{problem.name}-{name}.safetensors")
    assert plugin_class("generator", "ddpm")(FAST).ready(problem) is None
    other = plugin_class("generator", "ddpm")(FAST).ready(create_problem("tabletop",
                                                                         {"horizon": 12}))
    assert "the shipped one does not fit" in other and "bench train" in other


def test_a_run_from_before_a_new_training_setting_resumes(problem, dataset, tmp_path):
    """A run whose stored training settings lack one added since (held_out_sampler) resumes
    when the new setting's default applies; it was refused as 'training settings differ'."""
    from generators.diffusion import checkpoint

    settings = {**RUN, "network": TINY_NET, "epochs": 2, "checkpoint_every": 1,
                "held_out_problems": 2, "held_out_steps": 3}
    cls = plugin_class("generator", "ddpm")
    out = tmp_path / "run"
    cls(FAST).train(problem, dataset, cls.train_settings({**settings, "epochs": 1}), out)
    meta = checkpoint.read_meta(out / "last.safetensors")
    training = {k: v for k, v in meta.training.items() if k != "held_out_sampler"}
    old = meta.model_copy(update={"training": training})
    old = old.model_copy(update={"meta_sha256": old.content_digest()})
    (out / "last.json").write_text(old.model_dump_json(indent=2))
    cls(FAST).train(problem, dataset, cls.train_settings(settings), out, resume=True)
    assert checkpoint.read_meta(out / "last.safetensors").epochs_done == 2
    with pytest.raises(BenchError, match="training settings differ"):
        cls(FAST).train(problem, dataset, cls.train_settings(
            {**settings, "epochs": 3, "held_out_sampler": "ddim"}), out, resume=True)


def _as_if_from_before(out, key):
    """Rewrite run ``out``'s last checkpoint as a version without the training setting ``key``
    wrote it: the key absent, the metadata's checksum over what remains."""
    from generators.diffusion import checkpoint

    meta = checkpoint.read_meta(out / "last.safetensors")
    training = {k: v for k, v in meta.training.items() if k != key}
    old = meta.model_copy(update={"training": training})
    old = old.model_copy(update={"meta_sha256": old.content_digest()})
    (out / "last.json").write_text(old.model_dump_json(indent=2))


def test_a_run_from_before_augment_resumes_only_as_unaugmented(problem, dataset, tmp_path):
    """`augment` came in off and later became the default: a run recorded without the key
    trained without it, so resuming it under today's default is refused (it would continue
    another recipe), and resuming with augment=false continues it."""
    from generators.diffusion import checkpoint

    settings = {**RUN, "network": TINY_NET, "epochs": 1, "checkpoint_every": 1,
                "held_out_problems": 0, "augment": False}
    cls = plugin_class("generator", "ddpm")
    out = tmp_path / "run"
    cls(FAST).train(problem, dataset, cls.train_settings(settings), out)
    _as_if_from_before(out, "augment")
    today = {k: v for k, v in settings.items() if k != "augment"}
    assert cls.train_settings(today).augment is True
    with pytest.raises(BenchError, match=r"training settings differ \(augment\)"):
        cls(FAST).train(problem, dataset, cls.train_settings({**today, "epochs": 2}), out,
                        resume=True)
    cls(FAST).train(problem, dataset, cls.train_settings({**settings, "epochs": 2}), out,
                    resume=True)
    assert checkpoint.read_meta(out / "last.safetensors").epochs_done == 2


@pytest.mark.parametrize("name", ["ddpm", "constrained"])
def test_the_state_term_trains_and_is_recorded(problem, dataset, tmp_path, name):
    """state_loss_weight > 0 adds the rollout term to the loss of a real run (the weights
    differ from the same run without it) and the checkpoint records the weight."""
    from safetensors.numpy import load_file

    from generators.diffusion import checkpoint

    settings = {**RUN, "network": TINY_NET, "epochs": 2, "checkpoint_every": 1,
                "held_out_problems": 0, "mu_gt_draws": 4, "mu_gt_grid": 3, "k_max": 100}
    if name == "ddpm":
        settings = {k: v for k, v in settings.items() if not k.startswith(("mu_gt", "k_max"))}
    cls = plugin_class("generator", name)
    for weight in (0.0, 3.0):
        cls(FAST).train(problem, dataset, cls.train_settings(
            {**settings, "state_loss_weight": weight}), tmp_path / str(weight))
    meta = checkpoint.read_meta(tmp_path / "3.0" / "last.safetensors")
    assert meta.training["state_loss_weight"] == 3.0
    off, on = (load_file(tmp_path / d / "last.safetensors") for d in ("0.0", "3.0"))
    assert any(not np.array_equal(off[k], on[k]) for k in off if k.startswith("model."))


def test_the_state_term_scales_each_component_by_its_spread(problem, dataset):
    """The state term divides the rollout by each component's standard deviation over the
    training rollouts, and a dataset whose rollout is not finite is refused in one line."""
    import torch

    from bench.errors import BenchError
    from generators.diffusion.normaliser import MinMaxNormaliser
    from generators.diffusion.state_term import StateTerm

    normaliser = MinMaxNormaliser.fit(dataset.x, dataset.y)
    term = StateTerm.fit(problem, dataset.x, dataset.y, normaliser, torch.device("cpu"))
    states = np.asarray(problem.rollout(np.asarray(dataset.x), np.asarray(dataset.y)))
    spread = states.reshape(-1, states.shape[-1]).std(axis=0)
    np.testing.assert_allclose(term.spread.numpy(), np.maximum(spread, 1e-6 * spread.max()),
                               rtol=1e-5)
    x = torch.tensor(normaliser.normalise_x(np.asarray(dataset.x[:3])), dtype=torch.float32)
    y_raw = torch.tensor(np.asarray(dataset.y[:3]), dtype=torch.float32)
    np.testing.assert_allclose(term(x, y_raw).numpy(), states[:3] / term.spread.numpy(),
                               rtol=1e-4, atol=1e-4)
    bad = np.asarray(dataset.x[:2], np.float64).copy()
    bad[0, 0] = np.nan
    with pytest.raises(BenchError, match="needs finite rollouts"):
        StateTerm.fit(problem, bad, dataset.y[:2], normaliser, torch.device("cpu"))


def test_a_constrained_run_from_before_violation_on_resumes_only_as_the_paper_loss(
        problem, dataset, tmp_path):
    """violation_on came in with the paper's one-step sample and its default later became the
    predicted x_0: a run recorded without the key scored the one-step sample, so resuming it
    under today's default is refused and resuming with violation_on=one_step continues it."""
    from generators.diffusion import checkpoint

    settings = {**RUN, "network": TINY_NET, "epochs": 1, "checkpoint_every": 1,
                "held_out_problems": 0, "mu_gt_draws": 4, "mu_gt_grid": 3, "k_max": 100,
                "violation_on": "one_step"}
    cls = plugin_class("generator", "constrained")
    assert cls.train_settings({}).violation_on == "predicted_x0"
    assert cls.train_settings(cls.train_presets["paper"]).violation_on == "one_step"
    out = tmp_path / "run"
    cls(FAST).train(problem, dataset, cls.train_settings(settings), out)
    _as_if_from_before(out, "violation_on")
    today = {k: v for k, v in settings.items() if k != "violation_on"}
    with pytest.raises(BenchError, match=r"training settings differ \(violation_on\)"):
        cls(FAST).train(problem, dataset, cls.train_settings({**today, "epochs": 2}), out,
                        resume=True)
    cls(FAST).train(problem, dataset, cls.train_settings({**settings, "epochs": 2}), out,
                    resume=True)
    assert checkpoint.read_meta(out / "last.safetensors").epochs_done == 2


def test_resumed_run_equals_an_uninterrupted_one(problem, dataset, tmp_path):
    from safetensors.numpy import load_file

    settings = {**RUN, "network": TINY_NET, "epochs": 4, "checkpoint_every": 1, "mu_gt_draws": 4,
                "mu_gt_grid": 3, "k_max": 100}
    cls = plugin_class("generator", "constrained")
    straight = cls(FAST)
    straight.train(problem, dataset, cls.train_settings(settings), tmp_path / "a")
    cut = cls(FAST)
    cut.train(problem, dataset, cls.train_settings({**settings, "epochs": 2}), tmp_path / "b")
    with pytest.raises(BenchError, match="already holds a training run"):
        cut.train(problem, dataset, cls.train_settings(settings), tmp_path / "b")
    with pytest.raises(BenchError, match="training settings differ"):
        cut.train(problem, dataset, cls.train_settings({**settings, "lr": 1e-4}),
                  tmp_path / "b", resume=True)
    cut.train(problem, dataset, cls.train_settings(settings), tmp_path / "b", resume=True)
    a, b = (load_file(tmp_path / d / "last.safetensors") for d in ("a", "b"))
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    meta = json.loads((tmp_path / "b" / "last.json").read_text())
    assert meta["epochs_done"] == 4 and len(meta["history"]) == 4


def test_held_out_problems_differ_from_training_ones(problem):
    held_out = seeds.held_out_params(problem, 0, 5)
    assert not np.isin(held_out, seeds.training_params(problem, 0, 5)).all(axis=1).any()


def test_float16_weights_halve_the_checkpoint_and_still_sample(problem, dataset, tmp_path):
    from safetensors.numpy import load_file

    cls = plugin_class("generator", "ddpm")
    runs = {}
    for dtype in ("float32", "float16"):
        generator = cls(FAST)
        settings = {**RUN, "network": TINY_NET, "epochs": 2, "weights_dtype": dtype}
        best = generator.train(problem, dataset, cls.train_settings(settings), tmp_path / dtype)
        runs[dtype] = (best.checkpoint, generator.sample(problem, dataset.y[:2], 3, seed=0))
    half, full = runs["float16"][0], runs["float32"][0]
    assert {a.dtype for a in load_file(half).values()} == {np.dtype("float16")}
    assert half.stat().st_size < 0.6 * full.stat().st_size
    # The same run stored at half precision samples nearly the same candidates.
    difference = np.abs(runs["float16"][1] - runs["float32"][1])
    assert difference.mean() < 0.02, difference.mean()


def _hybrid_step(problem, dataset, out, **change):
    """(total loss, V term, mu_GT table, the network's gradients) of one hybrid-loss step on
    a fixed batch of a tiny constrained run with ``change`` to its settings."""
    from generators.diffusion import training
    from generators.diffusion.settings import ConstrainedTrainSettings

    settings = ConstrainedTrainSettings(network=TINY_NET, batch_size=8, device="cpu",
                                        mu_gt_draws=2, mu_gt_grid=3, **change)
    trainer = training.Trainer(problem, dataset, settings, out, "constrained")
    trainer.setup()
    fast = settings.compile_violation or settings.native_violation
    assert (trainer.loss._compiled_violation is not None) == fast
    trainer.network.zero_grad()
    terms = trainer._loss(trainer.network, trainer.train_rows[:8],
                          torch.Generator().manual_seed(3))
    terms.total.backward()
    grads = torch.cat([p.grad.reshape(-1) for p in trainer.network.parameters()])
    return (float(terms.total.detach()), float(terms.violation.detach()),
            trainer.loss.mu_gt.values.clone(), grads)


def test_compiled_violation_gives_the_same_loss(problem, dataset, tmp_path, monkeypatch):
    """compile_violation routes the hybrid loss's V (and the mu_GT table's) through
    torch.compile; the values must not change. The "eager" backend captures the same graph
    without the minutes a cold inductor compile takes here."""
    from generators import violation_gradient

    monkeypatch.setattr(violation_gradient, "COMPILE_BACKEND", "eager")
    results = [_hybrid_step(problem, dataset, tmp_path / str(compiled),
                            compile_violation=compiled) for compiled in (False, True)]
    assert results[0][0] == pytest.approx(results[1][0], rel=1e-5)
    assert results[0][1] == pytest.approx(results[1][1], rel=1e-5)
    torch.testing.assert_close(results[0][2], results[1][2], rtol=1e-5, atol=1e-6)


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="no C compiler on this machine")
def test_native_violation_gives_the_same_loss_and_gradients(problem, dataset, tmp_path):
    """native_violation takes the hybrid loss's V (and the mu_GT table's) from the native
    kernel, V forward and its exact gradient backward: the loss, the mu_GT table and the
    network's gradients must be torch's (V in float64 instead of float32)."""
    from generators.diffusion.settings import ConstrainedTrainSettings

    results = [_hybrid_step(problem, dataset, tmp_path / str(native), lambda_vio=1.0,
                            native_violation=native) for native in (False, True)]
    assert results[0][1] > 0  # the V term is in play
    assert results[0][0] == pytest.approx(results[1][0], rel=1e-5)
    assert results[0][1] == pytest.approx(results[1][1], rel=1e-5)
    torch.testing.assert_close(results[0][2], results[1][2], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(results[0][3], results[1][3], rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="set one"):
        ConstrainedTrainSettings(network=TINY_NET, native_violation=True,
                                 compile_violation=True)


def test_violation_weights_weigh_each_family_of_v_by_hand(problem, dataset, tmp_path):
    """violation_weights scales each constraint family's terms of the V that L_vio scores
    (and mu_GT's): the trainer's V equals sum_f w_f V_f from the problem's family split."""
    from generators.diffusion import training
    from generators.diffusion.settings import ConstrainedTrainSettings

    weights = {"goal": 10.0, "obstacles": 0.5}
    settings = ConstrainedTrainSettings(network=TINY_NET, batch_size=8, device="cpu",
                                        mu_gt_draws=2, mu_gt_grid=3,
                                        violation_weights=weights)
    trainer = training.Trainer(problem, dataset, settings, tmp_path / "run", "constrained")
    trainer.setup()
    x = torch.rand(16, problem.n, generator=torch.Generator().manual_seed(0)) * 2 - 1
    y = torch.as_tensor(np.asarray(dataset.y[:1]).repeat(16, axis=0), dtype=torch.float32)
    x_raw = trainer.normaliser.unnormalise_x(x).double().numpy()
    parts = problem.violation_by_family(x_raw, y.double().numpy())
    assert all(parts[f].max() > 0 for f in weights)  # both families in play
    by_hand = sum(weights.get(f, 1.0) * v for f, v in parts.items())
    np.testing.assert_allclose(trainer.violation(x, y).numpy(), by_hand, rtol=1e-4, atol=1e-5)
    # the recorded setting, and the V of the held-out check stays the plain one
    assert trainer.checkpoint_meta("last", 0, 0, None, []).training["violation_weights"] == weights
    plain = problem.violation(trainer.normaliser.unnormalise_x(x), y).numpy()
    np.testing.assert_allclose(plain, sum(parts.values()), rtol=1e-4, atol=1e-5)


def test_violation_weights_of_one_change_nothing(problem, dataset, tmp_path):
    ones = {f: 1.0 for f in problem.constraint_families()}
    plain, weighted = (_hybrid_step(problem, dataset, tmp_path / name, lambda_vio=1.0, **change)
                       for name, change in (("plain", {}), ("ones", {"violation_weights": ones})))
    assert plain[1] > 0
    assert weighted[0] == pytest.approx(plain[0], rel=1e-6)
    torch.testing.assert_close(weighted[2], plain[2])
    torch.testing.assert_close(weighted[3], plain[3])


@pytest.mark.parametrize("change, message", [
    ({"violation_weights": {"gaol": 2.0}}, "has no constraint family gaol .its families: "),
    ({"violation_weights": {"goal": 2.0}, "compile_violation": True}, "plain batched V only"),
])
def test_bad_violation_weights_are_one_clear_error_before_any_work(problem, dataset, tmp_path,
                                                                   change, message):
    from generators.diffusion import training
    from generators.diffusion.settings import ConstrainedTrainSettings

    settings = ConstrainedTrainSettings(network=TINY_NET, device="cpu", **change)
    trainer = training.Trainer(problem, dataset, settings, tmp_path / "run", "constrained")
    with pytest.raises(BenchError, match=message):
        trainer.setup()
    assert not (tmp_path / "run").exists()
    with pytest.raises(ValueError):
        ConstrainedTrainSettings(violation_weights={"goal": -1.0})


def test_the_training_figure_says_when_a_run_had_no_held_out_check(trained, monkeypatch,
                                                                    tmp_path):
    # found by an outsider: with held_out_problems=0 two of its three panels were empty axes
    from generators.diffusion import checkpoint, figures

    meta = checkpoint.read_meta(trained[1])
    drawn = {}
    monkeypatch.setattr(figures, "save_figure_atomic",
                        lambda fig, path: drawn.setdefault("fig", fig) and path)
    without = meta.model_copy(update={"history": [e.model_copy(update={"held_out": None})
                                                  for e in meta.history]})
    figures.training_figure(without, tmp_path / "t.png")
    texts = [t.get_text() for ax in drawn.pop("fig").axes for t in ax.texts]
    assert texts == ["no held-out check in this run\n(held_out_problems=0)"] * 2
    if any(e.held_out is not None for e in meta.history):
        figures.training_figure(meta, tmp_path / "t.png")
        assert not [t for ax in drawn["fig"].axes for t in ax.texts]


def test_a_short_run_is_evaluated_at_most_once_per_100_steps(problem, dataset, tmp_path):
    # found by an outsider: 50 steps on a small dataset (an epoch a step) ran 20 evaluations,
    # each with its DDPM-500 held-out check, 2 minutes for seconds of training
    from generators.diffusion import checkpoint

    generator = plugin_class("generator", "ddpm")(FAST)
    settings = generator.train_settings({**RUN, "checkpoint_every": None, "epochs": 150,
                                         "held_out_problems": 0, "network": TINY_NET})
    summary = generator.train(problem, dataset, settings, tmp_path / "run")
    meta = checkpoint.read_meta(summary.checkpoint)
    assert meta.steps_done == meta.epochs_done == 150  # a step an epoch: the rows < batch 16
    assert [e.epoch for e in meta.history] == [100, 150]  # were 20: every 7 epochs
