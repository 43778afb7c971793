"""End-to-end regression: `bench data` -> `bench train` -> `bench run`, all through the real CLI,
at tiny size (the pipeline is in ``tests/e2e.py``), compared with ``tests/expected/
e2e_tabletop.json``. It must hold on any CPU (Intel and AMD round float32 differently) and
still catch a change of behaviour, so each stage pins what can be exact and gives the rest a
measured tolerance:

* **dataset**: seeds -> numpy starts -> IPOPT in float64. Counts and statuses exact, objectives
  to 1e-6 relative (IPOPT from the same numpy starts gave identical outcomes on an AMD EPYC and
  an Intel Xeon machine in the uniform rows of the earlier version of this test).
* **training**: float32 kernels. Perturbing the initial weights by a relative 1e-6 (about what
  rounding differences do, ``benchmarks/regression_spread.py``) moved the figures by at most
  1.5e-5 relative, and by at most 1.9e-4 with ``augment`` on (the default since; 4 repeats on
  the AMD machine, ``--repeats 4``); on the two CPUs the old test's sample figures agreed to
  1e-3. Tolerance 1e-3 relative.
* **run**: the candidates come from a *committed* checkpoint (``tests/expected/
  e2e-tabletop-ddpm.*``), so only float32 sampling differs between CPUs. Table 1 to 1e-3
  relative. uniform/ipopt starts from numpy draws and is held as the dataset is. ddpm/ipopt
  starts from float32 samples, and IPOPT can end elsewhere when a start moves in its sixth
  digit: moving the candidates by 1e-5 of each box span, 20 times, moved success by up to
  3/48, the median iteration count by up to 24% (63.5 -> 79), local optima per problem by up
  to 0.33 and the mean objective gap by up to 0.062 (``python benchmarks/regression_spread.py
  --repeats 20`` on the Intel machine); the tolerances below cover those ranges with a margin.
  A behaviour change of the sampler or of the model format moves Table 1 far more than 1e-3; a
  change of IPOPT's set-up moves the uniform rows, which are held exactly.

After an intended change of behaviour (a new default, a fixed bug), rewrite the stored values
with ``TRAJBENCH_UPDATE_EXPECTED=1 python -m pytest tests/test_regression.py`` and say in the
commit message why they moved. The committed checkpoint is the output of ``tests/e2e.py``'s
``train`` at the time it was made; it only needs remaking if the checkpoint format changes.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from tests import e2e

STORED = e2e.EXPECTED / "e2e_tabletop.json"
EXACT = 0.0
# |got - stored| <= tolerance * max(1, |stored|), per figure.
TOLERANCES = {
    "dataset": {"rows": EXACT, "kept": EXACT, "status_counts": EXACT,
                "objective_mean": 1e-6, "objective_min": 1e-6, "objective_max": 1e-6},
    "training": {"best_val_loss": 1e-3, "v_mean": 1e-3, "v_median": 1e-3},
    "table1": {"samples": EXACT, "v_mean": 1e-3, "v_std": 1e-3, "v_q25": 1e-3,
               "feasible_permille": EXACT},
    "table2 uniform/ipopt": {"samples": EXACT, "success": EXACT, "best_of_k": EXACT,
                             "iterations_median": EXACT, "optima_per_instance": EXACT,
                             "gap_mean": 1e-6},
    # measured ranges (see the docstring) with a margin
    "table2 ddpm/ipopt": {"samples": EXACT, "success": 5 / 48, "best_of_k": 1 / 6,
                          "iterations_median": 0.35, "optima_per_instance": 0.15,
                          "gap_mean": 0.1},
}


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("e2e")


@pytest.fixture(scope="module")
def dataset(root) -> Path:
    return e2e.make_dataset(root)


def dataset_figures(path: Path) -> dict[str, object]:
    info = json.loads(e2e.bench("data", "info", str(path), "--json").stdout)
    return {"rows": info["rows"], "kept": info["kept"], "status_counts": info["status_counts"],
            "objective_mean": info["objective"]["mean"],
            "objective_min": info["objective"]["min"], "objective_max": info["objective"]["max"]}


def close(got: object, want: object, tolerance: float) -> bool:
    if not isinstance(want, float | int) or isinstance(want, bool):
        return got == want
    if math.isnan(want) or math.isinf(want):
        return (math.isnan(got) and math.isnan(want)) or got == want
    return abs(got - want) <= tolerance * max(1.0, abs(want))


def check(stage: str, got: dict[str, dict[str, object]]) -> None:
    """Compare one stage's figures with the stored ones (or store them when asked to)."""
    stored = json.loads(STORED.read_text()) if STORED.is_file() else {}
    if os.environ.get("TRAJBENCH_UPDATE_EXPECTED"):
        stored[stage] = got
        STORED.write_text(json.dumps(stored, indent=2, sort_keys=True) + "\n")
        pytest.skip(f"rewrote the '{stage}' figures of {STORED.name}")
    want = stored[stage]
    assert set(got) == set(want), (stage, sorted(got), sorted(want))
    mismatches = []
    for group, figures in want.items():
        tolerances = TOLERANCES.get(group) or TOLERANCES[group.split()[0]]
        for name, value in figures.items():
            if not close(got[group][name], value, tolerances[name]):
                mismatches.append(f"{stage} {group} {name}: got {got[group][name]!r}, stored "
                                  f"{value!r} (tolerance {tolerances[name]:g})")
    assert not mismatches, "\n".join(mismatches)


def test_dataset_matches_the_stored_figures(dataset):
    check("dataset", {"dataset": dataset_figures(dataset)})


def test_training_matches_the_stored_figures(dataset, root):
    out = e2e.train(dataset, root / "model")
    check("training", {"training": e2e.training_figures(out)})


def test_run_of_the_pinned_checkpoint_matches_the_stored_figures(root):
    run_dir = e2e.run_pinned(root, "e2e")
    got = e2e.run_aggregates(run_dir)
    check("run", {f"{table} {key}": value for table in ("table1", "table2")
                  for key, value in got[table].items()})


def test_the_stored_figures_are_not_trivial():
    """A regression of a run where nothing works would be worthless: the stored figures keep
    some successes and failures, and a scored, finite model."""
    stored = json.loads(STORED.read_text())
    assert 0 < stored["dataset"]["dataset"]["kept"] < stored["dataset"]["dataset"]["rows"]
    run = stored["run"]
    assert {"table1 uniform", "table1 ddpm"} <= set(run)
    assert run["table1 ddpm"]["samples"] == e2e.RUN_PROBLEMS * e2e.RUN_PER_PROBLEM
    assert np.isfinite(run["table1 ddpm"]["v_mean"])
    for key in ("table2 uniform/ipopt", "table2 ddpm/ipopt"):
        assert 0 < run[key]["success"] < 1, key
