"""Hostile input and faults of training (issue 42), through the real CLI in subprocesses.

A checkpoint write that fails (here a real file-size limit, ``ulimit -f``) ends training with
one line saying how to go on, and ``--resume`` goes on from what is whole; a kill between the
weights file and its metadata file leaves a checkpoint that loads; training settings out of
range, and weights that are not finite, are one line and exit code 2.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from generators.diffusion import checkpoint as ckpt
from generators.diffusion.run_folder import BEST, LAST
from tests.conftest import run_bench
from tests.test_bad_input import CHECKPOINT, one_line_error, succeeded
from tests.test_generators import tiny_dataset_dir

ENV = {"COLUMNS": "200", "OMP_NUM_THREADS": "1"}
# the cheapest real training: 2 epochs of 1 step over the tiny tabletop dataset; its best
# checkpoint (float16 EMA weights) is about 170 kB, its last (network, EMA and Adam's
# moments in float32) about 1.3 MB
TINY_TRAIN = ("--problem", "tabletop", "--generator", "ddpm", "--epochs", "2", "--device", "cpu",
              "--train-set", "batch_size=16", "--train-set", "network.mlp_dims=[32,32]",
              "--train-set", "network.groups=4", "--train-set", "held_out_problems=0")
SAMPLE = ("sample", "--problem", "tabletop", "--generator", "ddpm", "--problems", "1",
          "--per-problem", "2", "--sampler", "ddim", "--steps", "2")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_dataset_dir(tmp_path_factory)


def train(*args: str, file_size_limit: int | None = None) -> subprocess.CompletedProcess[str]:
    """``bench train`` in a subprocess, under a file-size limit in bytes if given (writing
    past it fails with EFBIG: Python ignores the SIGXFSZ that would otherwise kill it)."""
    def limit() -> None:
        if file_size_limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, file_size_limit))

    return subprocess.run([sys.executable, "-m", "bench", "train", *args], capture_output=True,
                          text=True, env={**os.environ, **ENV}, timeout=180, check=False,
                          preexec_fn=limit)


def failed_after_starting(result: subprocess.CompletedProcess[str]) -> str:
    """The error line of a run that failed after its progress began (its header and bar come
    first): exit code 2, no traceback, one error line, the last."""
    __tracebackhide__ = True
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    lines = result.stderr.splitlines()
    assert [line for line in lines if "error" in line] == lines[-1:], result.stderr
    return lines[-1]


def test_a_failed_checkpoint_write_says_how_to_go_on_and_resume_trains_on(dataset: Path,
                                                                          tmp_path: Path):
    """Under ``ulimit -f`` the best checkpoint fits and the last does not: one line naming the
    file and --resume; the best stays whole; --resume (which said "nothing to resume") trains
    again from step 0 with a warning and writes both."""
    out = tmp_path / "run"
    args = (*TINY_TRAIN, "--data", str(dataset), "--out", str(out))
    line = failed_after_starting(train(*args, file_size_limit=600_000))
    assert f"cannot write {out / LAST}" in line and "--resume" in line, line
    assert not (out / LAST).exists()
    ckpt.read(out / BEST)  # whole
    stderr = succeeded(train(*args, "--resume"))
    assert f"warning: {out} has no {LAST}" in stderr, stderr
    assert ckpt.read(out / LAST)[1].epochs_done == 2
    assert ckpt.read(out / BEST)[1].epochs_done == 2


def _saved(folder: Path, tensors: dict, meta: ckpt.CheckpointMeta) -> Path:
    path = folder / "model.safetensors"
    ckpt.save(path, tensors, meta)
    return path


def test_a_write_killed_between_weights_and_metadata_loads_the_new_weights(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    """The state a kill between the two files leaves: the new weights file beside the old
    metadata file. It loads (it refused: "tensors do not match the checksum") as the new
    checkpoint, with one warning, and its metadata file is restored. (In-process: loading is
    the same call under every command, and `bench sample` spends seconds importing
    diffusers.)"""
    tensors, meta = ckpt.read(CHECKPOINT)
    old = _saved(tmp_path / "old", tensors, meta.model_copy(update={"command": "old"}))
    halved = {name: t / 2 if t.is_floating_point() else t for name, t in tensors.items()}
    new = _saved(tmp_path / "new", halved, meta.model_copy(update={"command": "new"}))
    shutil.copyfile(new, old)  # renamed into place; the kill came before the .json was
    capsys.readouterr()
    loaded, loaded_meta = ckpt.read(old)
    assert loaded_meta.command == "new" and ckpt.tensor_digest(loaded) == ckpt.tensor_digest(
        halved)
    warnings = capsys.readouterr().err.splitlines()
    assert len(warnings) == 1 and "described other weights" in warnings[0], warnings
    assert json.loads(ckpt.meta_path(old).read_text())["command"] == "new"
    ckpt.read(old)
    assert capsys.readouterr().err == ""  # restored: no warning again


@pytest.mark.parametrize(("generator", "setting", "name", "stated"), [
    ("ddpm", "betas=[2,-1]", "betas", "each in [0, 1)"),
    ("ddpm", "lr=1e300", "lr", "in (0, 1]"),
    ("constrained", "lambda_vio=1e300", "lambda_vio", "in [0, 1e6]"),
], ids=["betas-2-minus-1", "lr-1e300", "lambda_vio-1e300"])
def test_training_settings_out_of_range_are_one_line(dataset: Path, tmp_path: Path,
                                                     generator: str, setting: str, name: str,
                                                     stated: str):
    """Refused by the settings (they were a traceback from torch's Adam, or a divergence
    blamed on lr), with the range stated in what describe-generator shows."""
    line = one_line_error(run_bench("train", "--problem", "tabletop", "--generator", generator,
                                    "--data", str(dataset), "--out", str(tmp_path / "x"),
                                    "--train-set", setting, env=ENV))
    assert f"{name}" in line and "invalid training settings" in line, line
    assert not (tmp_path / "x").exists()
    described = json.loads(run_bench("describe-generator", generator, "--json").stdout)
    assert stated in described["train_settings"][name]["description"]


def test_a_checkpoint_with_non_finite_weights_is_refused(tmp_path: Path):
    """NaN weights under a valid checksum sampled silently ("V mean inf +- nan", with a numpy
    RuntimeWarning); now one line naming the file."""
    from safetensors.torch import save as to_bytes

    tensors, meta = ckpt.read(CHECKPOINT)
    name = next(n for n in sorted(tensors) if n.startswith("ema.") and tensors[n].numel() > 1)
    tensors = {**tensors, name: tensors[name].clone()}
    tensors[name].view(-1)[0] = float("nan")
    path = tmp_path / "nan.safetensors"  # written as trajbench writes one, checksums right
    path.write_bytes(to_bytes(tensors))
    meta = meta.model_copy(update={"format_version": ckpt.FORMAT_VERSION,
                                   "weights_sha256": ckpt.tensor_digest(tensors)})
    meta = meta.model_copy(update={"meta_sha256": meta.content_digest()})
    ckpt.meta_path(path).write_text(meta.model_dump_json())
    line = one_line_error(run_bench(*SAMPLE, "--checkpoint", str(path), env=ENV))
    assert str(path) in line and "not finite" in line and name in line, line


@pytest.mark.parametrize("values", [{"epochs": True}, {"steps": False}, {"betas": [0.9, True]}])
def test_true_or_false_is_no_training_count(values: dict) -> None:
    """`--train-set epochs=true` was read as 1 epoch (pydantic takes true for 1)."""
    from bench.errors import ConfigError
    from generators.ddpm import DDPMGenerator

    with pytest.raises(ConfigError, match="is not a number"):
        DDPMGenerator.train_settings(values)
