"""A training run's folder: which checkpoint ``--resume`` continues from, and what a failed
checkpoint write tells the user.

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

from bench.errors import BenchError, OutputError
from generators.diffusion import checkpoint
from generators.diffusion.checkpoint import CheckpointMeta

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
