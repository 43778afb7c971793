"""`bench train` and `bench sample` through the real CLI (`python -m bench`) in a subprocess."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_bench
from tests.test_generators import tiny_dataset_dir


def bench(*args: str) -> subprocess.CompletedProcess[str]:
    # One thread, as in-process tests (conftest): the same numbers on any machine, and no
    # oversubscription when the machine is shared.
    return run_bench(*args, env={"COLUMNS": "200", "OMP_NUM_THREADS": "1"}, timeout=180)


def one_line_error(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    return lines[0]


TRAIN = ("--epochs", "2", "--device", "cpu", "--seed", "1", "--train-set", "batch_size=16",
         "--train-set", "mu_gt_draws=4", "--train-set", "mu_gt_grid=3",
         "--train-set", "network.mlp_dims=[32,32,64]", "--train-set", "network.groups=4",
         "--train-set", "held_out_problems=3", "--train-set", "held_out_steps=5")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    dataset = tiny_dataset_dir(tmp_path_factory)
    out = tmp_path_factory.mktemp("cli") / "run"
    result = bench("train", "--problem", "tabletop", "--generator", "constrained",
                   "--data", str(dataset), "--out", str(out), *TRAIN)
    assert result.returncode == 0, result.stderr
    assert "best checkpoint:" in result.stderr and "L_diff" in result.stderr
    assert "L_vio" in result.stderr
    assert "held-out check of the kept model (3 validation problems" in result.stderr
    # "epoch B of E": E is how far the run trained (the last checkpoint), not the epoch at which
    # the kept one was written
    last = json.loads((out / "last.json").read_text())
    best = json.loads((out / "best.json").read_text())
    assert f"(epoch {best['best_epoch']} of {last['epochs_done']}," in " ".join(
        result.stderr.split())
    return out


def test_a_training_run_records_and_plots_what_it_measured(run_dir):
    """Every checkpoint's evaluation (validation per noise level, the held-out check by
    constraint family) is in the metadata, and `bench plot RUN` draws it."""
    meta = json.loads((run_dir / "last.json").read_text())
    assert meta["schedule"]["prediction_type"] in ("epsilon", "sample", "v_prediction")
    last = meta["history"][-1]
    assert [b["k_low"] for b in last["buckets"]] == [1, 101, 201, 301, 401]
    assert set(last["held_out"]["v_by_family"]) == {"obstacles", "goal"}
    assert last["held_out"]["samples"] == 4 and last["held_out"]["problems"] == 3
    result = bench("plot", str(run_dir))
    assert result.returncode == 0, result.stderr
    assert (run_dir / "plots" / "training.png").read_bytes()[:4] == b"\x89PNG"
    line = one_line_error(bench("plot", str(run_dir.parent)))
    assert "neither a benchmark run" in line


def test_train_then_sample_writes_samples_and_a_summary(run_dir, tmp_path):
    meta = json.loads((run_dir / "best.json").read_text())
    assert meta["generator"] == "constrained" and meta["epochs_done"] >= 1
    assert meta["command"].startswith("bench train --problem tabletop")
    assert meta["training"]["seed"] == 1 and meta["training"]["network"]["mlp_dims"] == [32, 32,
                                                                                        64]
    out = tmp_path / "samples.npz"
    result = bench("sample", "--problem", "tabletop", "--generator", "constrained",
                   "--checkpoint", str(run_dir / "best.safetensors"), "--problems", "3",
                   "--per-problem", "4", "--sampler", "ddim", "--steps", "10", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "12 samples" in result.stdout and "feasible" in result.stdout
    assert "25% quantile" in result.stdout
    with np.load(out) as samples:
        assert samples["x"].shape == (3, 4, 21) and samples["y"].shape == (3, 14)
        assert samples["violation"].shape == (3, 4)
        info = json.loads(str(samples["info"]))
    assert info["settings"]["sampler"] == "ddim" and info["settings"]["steps"] == 10
    assert info["feasible_per_mille"] == pytest.approx(
        1e3 * float(np.mean(samples_violation(out) < 1e-3)))
    assert info["median"] == pytest.approx(float(np.median(samples_violation(out))))


def samples_violation(path: Path) -> np.ndarray:
    with np.load(path) as samples:
        return samples["violation"]


def test_training_into_an_existing_run_needs_resume(run_dir, tmp_path_factory):
    dataset = tiny_dataset_dir(tmp_path_factory)
    line = one_line_error(bench("train", "--problem", "tabletop", "--generator", "constrained",
                                "--data", str(dataset), "--out", str(run_dir), *TRAIN))
    assert "--resume" in line


def test_bad_inputs_are_one_line_and_exit_2(run_dir, tmp_path):
    missing = one_line_error(bench("train", "--problem", "tabletop", "--generator", "ddpm",
                                   "--data", str(tmp_path / "nowhere")))
    assert "not a trajbench dataset" in missing
    untrainable = one_line_error(bench("train", "--problem", "tabletop", "--generator",
                                       "uniform", "--data", str(tmp_path)))
    assert "not trainable" in untrainable
    best = str(run_dir / "best.safetensors")
    horizon = one_line_error(bench("sample", "--problem", "tabletop", "--generator",
                                   "constrained", "--checkpoint", best, "--set", "horizon=12"))
    assert "horizon=10 (here 12)" in horizon
    other = one_line_error(bench("sample", "--problem", "twocar", "--generator", "constrained",
                                 "--checkpoint", best))
    assert "trained for 'tabletop'" in other
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"\x00" * 64)
    corrupt.with_suffix(".json").write_text((run_dir / "best.json").read_text())
    damaged = one_line_error(bench("sample", "--problem", "tabletop", "--generator",
                                   "constrained", "--checkpoint", str(corrupt)))
    assert "corrupt" in damaged


def test_non_finite_or_absurd_training_and_sampling_settings_are_one_line(run_dir, tmp_path):
    dataset = tiny_dataset_dir_for(run_dir)
    for setting, words in (("lr=Infinity", "lr"), ("epochs=1000000000000", "epochs"),
                           ("network.unet_dim=1000000000", "unet_dim"),
                           ("network.mlp_dims=[1000000000]", "mlp_dims")):
        line = one_line_error(bench("train", "--problem", "tabletop", "--generator", "ddpm",
                                    "--data", str(dataset), "--out", str(tmp_path / "x"),
                                    "--train-set", setting))
        assert words in line, line
    for setting, words in (("violation_weights.gaol=2", "no constraint family gaol"),
                           ("violation_weights.goal=NaN", "violation_weights.goal")):
        line = one_line_error(bench("train", "--problem", "tabletop", "--generator",
                                    "constrained", "--data", str(dataset), "--out",
                                    str(tmp_path / "x"), "--train-set", setting))
        assert words in line, line
    assert not (tmp_path / "x").exists()
    line = one_line_error(bench("sample", "--problem", "tabletop", "--generator", "ddpm",
                                "--checkpoint", str(run_dir / "best.safetensors"),
                                "--guidance-weight", "nan"))
    assert "--guidance-weight" in line and "finite" in line  # refused by the option's type


def tiny_dataset_dir_for(run_dir: Path) -> Path:
    return Path(json.loads((run_dir / "best.json").read_text())["command"].split(
        "--data ")[1].split(" ")[0])


def test_the_paper_preset_trains_the_authors_way_and_train_set_overrides_it(run_dir, tmp_path):
    dataset = tiny_dataset_dir_for(run_dir)
    out = tmp_path / "paper"
    result = bench("train", "--problem", "tabletop", "--generator", "ddpm", "--preset", "paper",
                   "--data", str(dataset), "--out", str(out), "--epochs", "1",
                   "--train-set", "network.kind=mlp", "--train-set", "network.mlp_dims=[32,32]",
                   "--train-set", "held_out_problems=0")
    assert result.returncode == 0, result.stderr
    training = json.loads((out / "best.json").read_text())["training"]
    assert training["schedule"]["prediction_type"] == "epsilon"
    assert (training["lr"], training["lr_schedule"], training["batch_size"]) == (8e-5,
                                                                                "constant", 512)
    assert training["steps"] is None and training["epochs"] == 1
    assert training["network"]["kind"] == "mlp"  # --train-set wins over the preset
    line = one_line_error(bench("train", "--problem", "tabletop", "--generator", "ddpm",
                                "--preset", "nope", "--data", str(dataset),
                                "--out", str(tmp_path / "nope")))
    assert "no training preset 'nope'" in line and "paper" in line


def test_training_on_the_best_solution_per_problem(run_dir, tmp_path):
    """train.solutions=best keeps the lowest-objective kept solution of each problem: the run
    records so, and trains on one row per problem of the dataset."""
    from bench.dataset import load_dataset
    from generators.diffusion.training import best_per_problem

    dataset_dir = tiny_dataset_dir_for(run_dir)
    dataset = load_dataset(dataset_dir)
    best = best_per_problem(dataset)
    problems = np.unique(dataset.problem_index)
    assert len(best.x) == len(problems) < len(dataset.x)
    for i in problems:  # each problem's row is one of its lowest objective
        assert best.objective[best.problem_index == i][0] == dataset.objective[
            dataset.problem_index == i].min()
    out = tmp_path / "best"
    result = bench("train", "--problem", "tabletop", "--generator", "ddpm", "--data",
                   str(dataset_dir), "--out", str(out), "--epochs", "1", "--device", "cpu",
                   "--train-set", "solutions=best", "--train-set", "batch_size=4",
                   "--train-set", "network.mlp_dims=[32,32]", "--train-set",
                   "held_out_problems=0")
    assert result.returncode == 0, result.stderr
    meta = json.loads((out / "best.json").read_text())
    assert meta["training"]["solutions"] == "best"
    assert meta["dataset_rows"] == len(problems)
