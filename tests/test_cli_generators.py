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


def test_sample_takes_generator_settings_as_bench_run_writes_them(tmp_path):
    """`bench sample --generator-set` takes KEY=VALUE, and NAME.KEY=VALUE as `bench run` and
    the docs write it (refused before as an unknown setting 'ddpm.sampler')."""
    out = tmp_path / "s.npz"
    result = run_bench("sample", "--problem", "tabletop", "--generator", "ddpm", "--problems",
                       "1", "--per-problem", "2", "--generator-set", "ddpm.sampler=ddim",
                       "--generator-set", "steps=4", "--out", str(out))
    assert result.returncode == 0, result.stderr
    import numpy as np

    with np.load(out) as samples:
        settings = json.loads(str(samples["info"]))["settings"]
    assert settings["sampler"] == "ddim" and settings["steps"] == 4


def test_a_generator_marks_which_of_its_settings_are_command_line_options():
    """bench sample's --steps, --checkpoint ... are the generator's own word (issue 39): a
    setting marked with bench.settings.OPTION is an option, named and checked as one."""
    from pydantic import Field

    from bench.generator import GeneratorSettings
    from bench.registry import plugin_class
    from bench.settings import OPTION, describe_fields, option_fields

    class Mine(GeneratorSettings):
        spread_scale: float = Field(1.0, json_schema_extra=OPTION)
        knob: int = 3

    assert option_fields(Mine) == {"--spread-scale": "spread_scale"}
    described = describe_fields(Mine)
    assert described["spread_scale"]["option"] == "--spread-scale"
    assert "option" not in described["knob"]
    assert set(option_fields(plugin_class("generator", "ddpm").Settings)) == {
        "--checkpoint", "--sampler", "--steps", "--guidance-weight", "--device"}
    assert option_fields(plugin_class("generator", "uniform").Settings) == {}
    # a generator whose settings redeclare a diffusion setting keeps it an option (guided
    # redeclares sampler and steps with its own defaults)
    from generators.diffusion.settings import DiffusionSettings

    for name in ("ddpm", "constrained", "guided"):
        assert set(option_fields(DiffusionSettings)) <= set(
            option_fields(plugin_class("generator", name).Settings)), name
    text = run_bench("describe-generator", "ddpm", env={"COLUMNS": "200"}).stdout
    assert "(option --steps)" in text
    sample = ("sample", "--problem", "tabletop", "--generator")
    for args, words in (((*sample, "ddpm", "--steps=0"), "--steps 0: invalid settings"),
                        ((*sample, "ddpm", "--steps"), "--steps needs a value"),
                        ((*sample, "ddpm", "--batch-size", "3"),
                         "generator 'ddpm' takes no --batch-size (its options: --checkpoint"),
                        ((*sample, "ddpm", "stray"), "unrecognized argument 'stray'"),
                        (("list", "--steps", "3"), "unrecognized arguments: --steps 3")):
        result = run_bench(*args)
        assert result.returncode == 2 and words in result.stderr, (args, result.stderr)
        assert "Traceback" not in result.stderr and len(result.stderr.splitlines()) == 1
