"""The default training recipe learns its condition: a tiny model trained for seconds on a tiny
tabletop dataset sends its samples to the goal corner that y asks for.

This is the failure the issue on models that learn was about. Measured on this test's data and
budget: the previous defaults (epsilon prediction, Adam at 8e-5 constant) put 45% of the
samples at the right corner (chance: 25%); the default recipe 99% (x_0 prediction; v: 99%;
epsilon with the new optimiser settings: 95% on this short horizon-10 problem, while at the
paper's horizon 80 epsilon models stay at chance, docs/measurements/models.md#recipe).
"""

from __future__ import annotations

import numpy as np
import pytest

from bench import seeds
from bench.registry import create_problem, plugin_class

CORNERS = np.array([[1.0, 1.0], [1.0, 9.0], [9.0, 1.0], [9.0, 9.0]])
# Only the size of the run is changed; prediction type, learning-rate schedule, guidance
# and sampler are the defaults under test.
SIZE = {"network": {"mlp_dims": [64, 64], "groups": 8, "time_dim": 16, "time_emb_dim": 32,
                    "cond_hidden": 32, "cond_emb_dim": 32},
        "steps": 800, "batch_size": 64, "held_out_problems": 0, "device": "cpu", "seed": 0}


@pytest.fixture(scope="module")
def tiny_tabletop(tmp_path_factory):
    """60 tabletop problems at horizon 10 x 2 uniform starts, solved by IPOPT."""
    from bench.dataset import load_dataset
    from bench.running import data
    from bench.running.execution import ExecutionSettings

    problem = create_problem("tabletop", {"horizon": 10})
    refiner = plugin_class("refiner", "ipopt")()
    spec = data.GenerationSpec(problem=problem.name,
                               problem_settings=problem.settings.model_dump(mode="json"),
                               refiner=refiner.name,
                               refiner_settings=refiner.settings.model_dump(mode="json"),
                               seed=0, problems=60, starts=2, problems_per_shard=60)
    out = tmp_path_factory.mktemp("learning") / "data"
    data.generate(spec, out, ExecutionSettings(workers=1))
    return problem, load_dataset(out, problem)


def right_corner_share(problem, generator, problems: int = 20, per_problem: int = 5) -> float:
    y = seeds.held_out_params(problem, 0, problems)
    x = generator.sample(problem, y, per_problem, seed=0).reshape(-1, problem.n)
    final = problem.rollout(x, np.repeat(y, per_problem, axis=0))[:, -1, :2]
    nearest = CORNERS[np.argmin(((final[:, None] - CORNERS) ** 2).sum(-1), axis=1)]
    return float(np.mean(np.all(nearest == np.repeat(y[:, -2:], per_problem, axis=0), axis=1)))


def test_the_default_recipe_sends_samples_to_the_goal_corner(tiny_tabletop, tmp_path):
    problem, dataset = tiny_tabletop
    cls = plugin_class("generator", "ddpm")
    generator = cls()
    generator.train(problem, dataset, cls.train_settings(SIZE), tmp_path / "run")
    share = right_corner_share(problem, generator)
    assert share >= 0.9, f"only {share:.0%} of samples end at the goal corner"
