"""A training run's folder: which checkpoint ``--resume`` continues from and whether it may,
what the ``last`` checkpoint holds to continue, and what a failed checkpoint write tells the
user.

Checkpoints are written whole or not at all (:func:`.checkpoint.save`), best before last, so
a write that fails (a full disk, a file-size limit) leaves every checkpoint written before it
whole. ``--resume`` continues from ``last``; where the run never wrote one (the write of the
first ``last`` failed after ``best``, or of ``best`` after the mu_GT table), it trains again
from step 0, with a warning: every draw is seeded, so it retraces the steps the first
attempt took, and replaces ``best`` at its first checkpoint.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

from bench.errors import BenchError, OutputError
from bench.problem import Problem
from generators.diffusion import checkpoint
from generators.diffusion.checkpoint import CheckpointMeta
from generators.diffusion.model import ema_tensors
from generators.diffusion.settings import TrainSettings

BEST, LAST, MU_GT = "best.safetensors", "last.safetensors", "mu_gt.safetensors"


def resume_point(out: Path, resume: bool,
                 check: Callable[[CheckpointMeta], None]) -> CheckpointMeta | None:
    """The metadata of the checkpoint the run in ``out`` continues from (None: from step 0),
    each recorded run first passed to ``check`` (which refuses one made otherwise)."""
    last = out / LAST
    if resume:
        if last.is_file():
            meta = checkpoint.read_meta(last)
            check(meta)
            return meta
        earlier = [out / name for name in (BEST, MU_GT) if (out / name).is_file()]
        if not earlier:
            raise BenchError(f"nothing to resume in {out} (no {LAST}); run the same command "
                             "without --resume to start")
        check(checkpoint.read_meta(earlier[0]))
        print(f"warning: {out} has no {LAST} (its write failed?): training again from step 0 "
              f"(seeded: the same steps); {earlier[0].name} is kept until the run writes "
              "its first checkpoint", file=sys.stderr)
        return None
    if last.exists() or (out / BEST).exists():
        raise BenchError(f"{out} already holds a training run; pass --resume to continue it "
                         "or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    return None


def failed_write(out: Path, err: OutputError) -> OutputError:
    """``err`` (a checkpoint that could not be written) with how to go on."""
    kept = [name for name in (BEST, LAST, MU_GT) if (out / name).is_file()]
    if not kept:
        return OutputError(f"{err}; make room and run the same command again")
    return OutputError(f"{err}; the checkpoints written before are whole ({', '.join(kept)}): "
                       "make room and run the same command with --resume")


def check_resumable(out: Path, meta: CheckpointMeta, problem: Problem, generator: str,
                    fingerprint: str, settings: TrainSettings) -> None:
    """Refuse to continue the run ``meta`` describes unless it is this one: the same problem,
    generator, data and training settings, but for those that do not change the optimisation's
    path."""
    reason = checkpoint.mismatch(meta, problem, generator)
    if reason:
        raise BenchError(f"cannot resume {out}: {reason}")
    if meta.dataset_fingerprint != fingerprint:
        raise BenchError(f"cannot resume {out}: it was trained on other data "
                         f"(fingerprint {meta.dataset_fingerprint}, this data {fingerprint})")
    free = {"epochs", "device", "checkpoint_every", "weights_dtype", "select_best_by"}
    ours = settings.model_dump(mode="json", exclude=free)
    recorded = settings.as_recorded(meta.training)
    try:  # as this version reads them: a setting added since takes its default (or the
        # value the run had before the setting existed, where its default changed)
        theirs = type(settings)(**recorded).model_dump(mode="json", exclude=free)
    except (TypeError, ValueError):  # pydantic's ValidationError is a ValueError
        theirs = {k: v for k, v in recorded.items() if k not in free}
    differ = sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))
    if differ:
        raise BenchError(f"cannot resume {out}: training settings differ "
                         f"({', '.join(differ)}); only {', '.join(sorted(free))} may change")


def last_tensors(ema: nn.Module, network: nn.Module,
                 optimiser: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    """What ``last`` holds: the EMA weights (``ema.*``), the network's (``model.*``) and the
    optimiser's state (``optim.{parameter}.{name}``)."""
    tensors = ema_tensors(ema)
    tensors.update({f"model.{k}": v for k, v in network.state_dict().items()})
    for i, state in optimiser.state_dict()["state"].items():
        for key, value in state.items():
            tensors[f"optim.{i}.{key}"] = torch.as_tensor(value)
    return tensors


def restore_last(tensors: dict[str, torch.Tensor], network: nn.Module, ema: nn.Module,
                 optimiser: torch.optim.Optimizer, device: torch.device) -> None:
    """Load :func:`last_tensors` back into the network, its EMA and the optimiser."""
    def part(prefix: str) -> dict[str, torch.Tensor]:
        return {k.removeprefix(prefix): v for k, v in tensors.items() if k.startswith(prefix)}

    network.load_state_dict(part("model."))
    ema.load_state_dict(part("ema."))
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in part("optim.").items():
        index, name = key.split(".", 1)
        state.setdefault(int(index), {})[name] = value.to(device)
    for entry in state.values():  # Adam keeps its step count on the CPU
        if "step" in entry:
            entry["step"] = entry["step"].cpu()
    groups = optimiser.state_dict()["param_groups"]
    optimiser.load_state_dict({"state": state, "param_groups": groups})
