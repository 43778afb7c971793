"""The one-step student (``distilled``): a real distillation of a real (tiny) teacher, what its
checkpoint records, that it samples in one network evaluation, resume, and the mistakes a user
can make with it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bench.errors import BenchError
from bench.registry import create_problem, plugin_class
from tests.conftest import run_bench

# the tiny tabletop problem and its IPOPT dataset, the fixtures of the generator tests
from tests.test_generators import FAST, RUN, TINY_NET, dataset, problem, tiny_dataset_dir

__all__ = ["dataset", "problem"]  # fixtures, used by name

TEACHER_RUN = {**RUN, "network": TINY_NET, "epochs": 100, "held_out_problems": 0}
STUDENT_RUN = {"epochs": 100, "batch_size": 16, "lr": 1e-3, "checkpoint_every": 50,
               "device": "cpu", "held_out_problems": 2, "held_out_samples": 2}


@pytest.fixture(scope="module")
def teacher(problem, dataset, tmp_path_factory):
    """A tiny vanilla model, trained for real: the teacher's checkpoint."""
    cls = plugin_class("generator", "ddpm")
    out = tmp_path_factory.mktemp("teacher")
    return cls(FAST).train(problem, dataset, cls.train_settings(TEACHER_RUN), out).checkpoint


@pytest.fixture(scope="module")
def student(problem, dataset, teacher, tmp_path_factory):
    cls = plugin_class("generator", "distilled")
    out = tmp_path_factory.mktemp("student")
    events: list = []
    summary = cls().train(problem, dataset, cls.train_settings(
        {**STUDENT_RUN, "teacher": str(teacher)}), out, on_progress=events.append)
    return summary.checkpoint, events


def _one_step_error(model, teacher_model, y_norm, noise):
    """Mean squared distance, in the normalised units, of ``model``'s one network evaluation
    from the teacher's DPM-Solver++ 5-step sample of the same noise."""
    from generators.diffusion.sampling import reverse_process
    from generators.diffusion.settings import DiffusionSettings

    generator = torch.Generator().manual_seed(0)
    target = reverse_process(teacher_model.network, y_norm, noise.shape[1],
                             teacher_model.schedule, DiffusionSettings(sampler="dpm", steps=5),
                             generator, noise=noise)
    t = torch.full((len(noise),), teacher_model.schedule.num_train_timesteps - 1)
    with torch.no_grad():
        one = model.network(noise, t, y_norm).clamp(-1.0, 1.0)
    return float(((one - target) ** 2).mean())


def test_a_student_learns_its_teachers_map_from_noise_to_sample(problem, dataset, teacher,
                                                                student):
    """The student starts as the teacher's network and ends far closer to the teacher's
    5-step samples than that network's own one-step guess, on noise it never saw; its
    checkpoint records the teacher, the x_0 prediction and the teacher's training seconds."""
    from generators.diffusion import checkpoint
    from generators.diffusion.model import DiffusionModel

    path, events = student
    teacher_model = DiffusionModel.from_checkpoint(teacher, torch.device("cpu"))
    model = DiffusionModel.from_checkpoint(path, torch.device("cpu"))
    rng = torch.Generator().manual_seed(123)
    y = np.repeat(np.asarray(dataset.y[:4]), 8, axis=0)
    y_norm = torch.tensor(teacher_model.normaliser.normalise_y(y), dtype=torch.float32)
    noise = torch.randn((len(y), problem.n), generator=rng)
    before = _one_step_error(teacher_model, teacher_model, y_norm, noise)
    after = _one_step_error(model, teacher_model, y_norm, noise)
    assert after < 0.5 * before, (before, after)  # measured: 0.114 -> 0.019

    meta = checkpoint.read_meta(path)
    teacher_meta = checkpoint.read_meta(teacher)
    assert meta.generator == "distilled" and meta.training["teacher"] == str(teacher)
    assert meta.schedule.prediction_type == "sample"
    assert meta.network == teacher_meta.network
    assert meta.normaliser == teacher_meta.normaliser
    assert meta.cost.cpu_s > teacher_meta.cost.cpu_s  # the teacher's seconds, then its own
    assert meta.cost.sessions == teacher_meta.cost.sessions + 1


def test_a_student_samples_in_one_network_evaluation(problem, dataset, student):
    """``distilled`` draws each candidate with one forward pass, its output clamped and
    unnormalised: the same as evaluating the network by hand."""
    from generators.diffusion.model import chunk_seed

    path, _ = student
    generator = plugin_class("generator", "distilled")({"checkpoint": str(path),
                                                        "device": "cpu"})
    model = generator.model(problem)
    calls = []
    handle = model.network.register_forward_hook(lambda *a: calls.append(1))
    y = np.asarray(dataset.y[:2])
    x = model.sample(y, 3, generator.settings, seed=7)
    handle.remove()
    assert len(calls) == 1
    noise = torch.randn((6, problem.n), generator=torch.Generator().manual_seed(
        chunk_seed(7, 0)))
    y_norm = torch.tensor(np.repeat(model.normaliser.normalise_y(y), 3, axis=0),
                          dtype=torch.float32)
    t = torch.full((6,), model.schedule.num_train_timesteps - 1)
    with torch.no_grad():
        by_hand = model.network(noise, t, y_norm).clamp(-1.0, 1.0).double().numpy()
    np.testing.assert_allclose(x.reshape(6, -1), model.normaliser.unnormalise_x(by_hand),
                               rtol=1e-5, atol=1e-6)
    assert plugin_class("generator", "distilled")().sampling_note().startswith("one step")


def test_a_resumed_distillation_equals_an_uninterrupted_one(problem, dataset, teacher,
                                                            tmp_path):
    from safetensors.numpy import load_file

    cls = plugin_class("generator", "distilled")
    settings = {**STUDENT_RUN, "teacher": str(teacher), "epochs": 4, "checkpoint_every": 1,
                "held_out_problems": 0}
    cls().train(problem, dataset, cls.train_settings(settings), tmp_path / "a")
    cls().train(problem, dataset, cls.train_settings({**settings, "epochs": 2}), tmp_path / "b")
    cls().train(problem, dataset, cls.train_settings(settings), tmp_path / "b", resume=True)
    a, b = (load_file(tmp_path / d / "last.safetensors") for d in ("a", "b"))
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_the_mistakes_a_user_can_make_with_a_student(problem, dataset, teacher, tmp_path):
    cls = plugin_class("generator", "distilled")
    with pytest.raises(BenchError, match="needs a teacher"):
        cls().train(problem, dataset, cls.train_settings({**STUDENT_RUN}), tmp_path / "a")
    with pytest.raises(BenchError, match="takes its network from the teacher"):
        cls.train_settings({"teacher": str(teacher), "network": {"mlp_dims": [8, 8, 8]}})
    with pytest.raises(BenchError, match="augment must be false"):
        cls.train_settings({"teacher": str(teacher), "augment": True})
    with pytest.raises(BenchError, match="teacher_sampler"):
        cls.train_settings({"teacher": str(teacher), "teacher_sampler": "ddpm"})
    with pytest.raises(BenchError, match="samples in one step"):
        cls({"steps": 5})
    other = create_problem("twocar")
    with pytest.raises(BenchError, match="does not fit"):
        cls().train(other, dataset, cls.train_settings({**STUDENT_RUN,
                                                        "teacher": str(teacher)}),
                    tmp_path / "b")


def test_bench_train_without_a_teacher_is_one_line_and_exit_2(tmp_path_factory, tmp_path):
    data = tiny_dataset_dir(tmp_path_factory)
    result = run_bench("train", "--problem", "tabletop",
                       "--generator", "distilled", "--data", str(data), "--out",
                       str(tmp_path / "run"))
    assert result.returncode == 2, result.stderr
    assert "needs a teacher" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "run" / "best.safetensors").exists()
