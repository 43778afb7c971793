"""`bench describe-generator`: a generator's settings (and training settings) as a user reads
them, like describe-refiner, and one clear line for a bad name or setting."""

from __future__ import annotations

import json

from tests.conftest import run_bench


def test_describe_generator_lists_sampling_and_training_settings():
    result = run_bench("describe-generator", "ddpm", "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert info["name"] == "ddpm" and info["trainable"]
    assert info["settings"]["sampler"]["default"] == "ddpm"
    assert info["train_presets"]["paper"]["schedule"] == {"prediction_type": "epsilon"}
    assert "prediction_type" in info["train_settings"]["schedule"]["default"]
    text = run_bench("describe-generator", "guided", "--problem", "tabletop")
    assert text.returncode == 0, text.stderr
    assert "for tabletop: ready" in text.stdout and "guidance_step" in text.stdout
    knn = json.loads(run_bench("describe-generator", "knn", "--problem", "twocar",
                               "--json").stdout)
    assert not knn["trainable"] and "bench data --problem twocar" in knn["ready"]


def test_describe_generator_bad_input_is_one_line():
    for args, words in ((["nope"], "unknown generator 'nope'; known:"),
                        (["guided", "--set", "guidance_step=-1"], "guidance_step"),
                        (["guided", "--set", "base=uniform"], "not a diffusion generator")):
        result = run_bench("describe-generator", *args)
        assert result.returncode == 2, result.stdout + result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0] and "Traceback" not in result.stderr
