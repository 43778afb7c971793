"""Probe: does the ddpm model learn tabletop better from running means of its controls?

Single shooting makes the model predict the controls u^1..u^N, and a small error held over many
steps moves every later position. This probe trains the recipe screen's ddpm model (as
``recipe_ablation.py`` trains its variants: checkpoint_every 1000, no held-out sampling,
float32 weights) on z = (t, z^1..z^N) with z^i = (u^1 + ... + u^i) / N, so the position at node
i is s + t z^i and an error in z^i moves that position alone; samples are mapped back with
u^i = N (z^i - z^(i-1)) and clipped to the box, then scored as the ablation scores (DDIM-50
and DDPM-500, 50 validation problems x 10).

    python benchmarks/representation_probe.py --data data/tabletop-1000x4 --seed 0 \\
        --representation running-mean --augment
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import recipe_ablation  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="a tabletop 1000 x 4 dataset")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--representation", choices=["decision", "running-mean"],
                        default="running-mean")
    parser.add_argument("--augment", action="store_true", help="train.augment=true")
    args = parser.parse_args()

    import torch

    from bench.registry import create_problem, plugin_class

    torch.set_num_threads(1)
    problem = create_problem("tabletop")
    steps, nu = problem.horizon, problem.nu

    def to_z(x: np.ndarray) -> np.ndarray:
        u = x[..., 1:].reshape(*x.shape[:-1], steps, nu)
        z = np.cumsum(u, axis=-2) / steps
        return np.concatenate([x[..., :1], z.reshape(*x.shape[:-1], steps * nu)], -1)

    def to_x(z: np.ndarray) -> np.ndarray:
        c = z[..., 1:].reshape(*z.shape[:-1], steps, nu)
        u = steps * np.diff(c, axis=-2, prepend=0.0)
        return np.concatenate([z[..., :1], u.reshape(*z.shape[:-1], steps * nu)], -1)

    dataset = recipe_ablation.subset(args.data, 1000, 4, problem)
    mapped = args.representation == "running-mean"
    if mapped:
        assert np.allclose(to_x(to_z(dataset.x)), dataset.x)
        dataset = dataclasses.replace(dataset, x=to_z(dataset.x))
    cls = plugin_class("generator", "ddpm")
    settings = cls.train_settings({"checkpoint_every": 1000, "held_out_problems": 0,
                                   "weights_dtype": "float32", "augment": args.augment,
                                   "seed": args.seed, "device": "cpu"})
    generator = cls()
    with tempfile.TemporaryDirectory() as out:
        started = time.perf_counter()
        generator.train(problem, dataset, settings, Path(out))
        train_s = time.perf_counter() - started
        model = generator.model(problem)

        class Mapped:
            def sample(self, *a, **k):
                z = model.sample(*a, **k)
                return to_x(z) if mapped else z

        samplings = {"ddim50": {"sampler": "ddim", "steps": 50, "guidance_weight": 0.0},
                     "ddpm500": {}}
        scores = {name: recipe_ablation.score(problem, Mapped(), sampling, 50, 10)
                  for name, sampling in samplings.items()}
    print(json.dumps({"seed": args.seed, "representation": args.representation,
                      "augment": args.augment, "train_s": train_s, "scores": scores}))


if __name__ == "__main__":
    main()
