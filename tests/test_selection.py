"""Which checkpoint a training run keeps as ``best``: by default the last one (the end of the
learning-rate decay), because on tabletop the validation loss goes flat after a third of the
run while the samples keep improving (docs/measurements/models.md#keep-last-checkpoint); a
finished run trained under another criterion is resumed to keep its last checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
from safetensors.numpy import load_file

from bench.dataset import load_dataset
from bench.registry import create_problem, plugin_class
from tests.test_generators import FAST, RUN, SMALL, TINY_NET, tiny_dataset_dir

SETTINGS = {**RUN, "network": TINY_NET, "epochs": 3, "checkpoint_every": 1,
            "held_out_problems": 0}


@pytest.fixture(scope="module")
def problem():
    return create_problem("tabletop", SMALL)


@pytest.fixture(scope="module")
def dataset(problem, tmp_path_factory):
    return load_dataset(tiny_dataset_dir(tmp_path_factory), problem)


def _same_weights(best, last):
    from generators.diffusion import checkpoint

    a, _ = checkpoint.read(best)
    b, _ = checkpoint.read(last)
    ema = sorted(k for k in b if k.startswith("ema."))
    assert ema and sorted(a) == ema
    for key in ema:  # best stores them in float16: half a unit in the 11th bit
        np.testing.assert_allclose(a[key].float().numpy(), b[key].float().numpy(),
                                   rtol=1e-3, atol=1e-5, err_msg=key)


def test_the_default_keeps_the_last_checkpoint(problem, dataset, tmp_path):
    from generators.diffusion import checkpoint

    cls = plugin_class("generator", "ddpm")
    settings = cls.train_settings(SETTINGS)
    assert settings.select_best_by == "last"
    cls(FAST).train(problem, dataset, settings, tmp_path / "run")
    best = checkpoint.read_meta(tmp_path / "run" / "best.safetensors")
    last = checkpoint.read_meta(tmp_path / "run" / "last.safetensors")
    assert best.best_epoch == last.epochs_done == 3
    _same_weights(tmp_path / "run" / "best.safetensors", tmp_path / "run" / "last.safetensors")


def test_a_finished_run_resumed_with_last_keeps_its_last_checkpoint(problem, dataset,
                                                                    tmp_path, monkeypatch):
    from generators.diffusion import checkpoint, training

    cls = plugin_class("generator", "constrained")
    settings = {**SETTINGS, "mu_gt_draws": 4, "mu_gt_grid": 3, "k_max": 100,
                "select_best_by": "val_loss"}
    out = tmp_path / "run"
    # a criterion under which the first evaluation stays best, whatever the float results
    with monkeypatch.context() as patch:
        patch.setattr(training.Trainer, "_score", lambda self, e: float(e.step))
        cls(FAST).train(problem, dataset, cls.train_settings(settings), out)
    assert checkpoint.read_meta(out / "best.safetensors").best_epoch == 1
    before = load_file(out / "last.safetensors")
    cls(FAST).train(problem, dataset, cls.train_settings({**settings, "select_best_by": "last"}),
                    out, resume=True)
    best = checkpoint.read_meta(out / "best.safetensors")
    assert best.best_epoch == 3 and best.training["select_best_by"] == "last"
    assert checkpoint.read_meta(out / "last.safetensors").best_epoch == 3
    _same_weights(out / "best.safetensors", out / "last.safetensors")
    after = load_file(out / "last.safetensors")  # no training step ran
    for key in before:
        np.testing.assert_array_equal(before[key], after[key], err_msg=key)
