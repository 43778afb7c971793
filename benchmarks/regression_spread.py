"""How far the end-to-end regression figures move under float-rounding differences between CPUs.

``tests/test_regression.py`` compares a tiny `bench data` -> `bench train` -> `bench run` with
stored figures. Float32 kernels (training, sampling) round differently on other CPUs (Intel and
AMD differ), and IPOPT started from a candidate that moved in its sixth digit can end at another
local optimum, so some figures cannot be pinned exactly. This script measures how far each
figure moves when the inputs move by about as much as cross-CPU rounding moves them:

* training: the network's initial weights perturbed by a relative 1e-6 (rounding differences
  compound over training the same way, whatever their origin), ``--repeats`` times;
* refinement: the pinned checkpoint's candidates perturbed by 1e-5 of each box span (float32
  sampling over 20 DDIM steps moves them by less), ``--repeats`` times.

It prints each figure's unperturbed value and its range; the test's tolerances are set to
cover those ranges (see the docstring there). Run: ``python benchmarks/regression_spread.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests import e2e  # noqa: E402  (the test's own commands and aggregates)


def perturbed_training(root: Path, data: Path, repeats: int) -> dict[str, list[float]]:
    """Stage 2 figures of ``repeats`` trainings whose initial weights moved by 1e-6."""
    from generators.diffusion import training

    build = training.build_network
    figures: dict[str, list[float]] = {}
    for repeat in range(repeats + 1):
        def perturbed(*args, repeat=repeat, **kwargs):
            network = build(*args, **kwargs)
            if repeat:
                generator = torch.Generator().manual_seed(repeat)
                with torch.no_grad():
                    for p in network.parameters():
                        p.mul_(1 + 1e-6 * torch.randn(p.shape, generator=generator))
            return network

        training.build_network = perturbed
        try:
            out = root / f"model-{repeat}"
            e2e.train_in_process(data, out)
        finally:
            training.build_network = build
        for name, value in e2e.training_figures(out).items():
            figures.setdefault(name, []).append(value)
    return figures


def perturbed_refinement(root: Path, repeats: int) -> dict[str, list[float]]:
    """Stage 3 ddpm/ipopt figures when the pinned model's candidates move by 1e-5 of the box."""
    run_dir = e2e.run_pinned(root, "pinned")
    figures: dict[str, list[float]] = {}
    rng = np.random.default_rng(0)
    for repeat in range(repeats + 1):
        noise_scale = 1e-5 if repeat else 0.0
        got = e2e.refine_stored_candidates(run_dir, "ddpm", noise_scale, rng)
        for name, value in got.items():
            figures.setdefault(name, []).append(value)
    return figures


def report(stage: str, figures: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    out = {}
    print(f"{stage}: figure, unperturbed, min, max, max |change| relative to max(1, |value|)")
    for name, values in figures.items():
        base = values[0]
        change = max(abs(v - base) for v in values) / max(1.0, abs(base))
        out[name] = {"value": base, "min": min(values), "max": max(values), "rel": change}
        print(f"  {name:24s} {base:12.6g} {min(values):12.6g} {max(values):12.6g} {change:10.3g}")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=8)
    parser.add_argument("--json", metavar="FILE", help="also write the ranges here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = e2e.make_dataset(root)
        train = report("training", perturbed_training(root, data, args.repeats))
        refine = report("refinement (ddpm/ipopt)", perturbed_refinement(root, args.repeats))
    if args.json:
        Path(args.json).write_text(json.dumps({"training": train, "refinement": refine},
                                              indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
