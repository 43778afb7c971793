"""Checkpoint files: ``NAME.safetensors`` (tensors) and ``NAME.json`` (a :class:`CheckpointMeta`).

Reading never unpickles: tensors come from safetensors, everything else from JSON validated
by pydantic. The JSON records a SHA-256 of the tensors and of its own content, so a damaged
weights file, or metadata edited by hand, is reported as corrupt rather than sampled from. A
checkpoint made for another problem, horizon or dimension, or by another generator, is
refused with one line naming the difference.

Format 2 added the prediction type (in ``schedule``), the evaluation history and the
metadata checksum; a format-1 checkpoint reads as an epsilon model with its tensors checked.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from bench.errors import BenchError
from bench.io import write_temp
from bench.settings import validation_message
from generators.diffusion.normaliser import MinMaxNormaliser
from generators.diffusion.settings import NetworkSettings, ScheduleSettings

if TYPE_CHECKING:
    import torch

    from bench.problem import Problem

FORMAT_VERSION = 2
SUFFIX = ".safetensors"


class CheckpointError(BenchError):
    """A checkpoint that is missing, corrupt, or made for something else."""


class NoiseBucket(BaseModel):
    """Validation in one range of diffusion steps k (low k = little noise)."""

    model_config = ConfigDict(extra="forbid", ser_json_inf_nan="constants")

    k_low: int
    k_high: int
    rows: int
    loss: float  # L_diff against the model's own target (eps, x_0 or v)
    x0_error: float  # mean squared error of the predicted x_0 (clamped), comparable across types


class HeldOutCheck(BaseModel):
    """Samples of fixed validation-stream problems, scored by the problem's V."""

    model_config = ConfigDict(extra="forbid", ser_json_inf_nan="constants")

    problems: int
    samples: int
    v_mean: float
    v_median: float
    feasible_permille: float
    v_by_family: dict[str, float] = {}  # mean V of each constraint family
    satisfied_by_family: dict[str, float] = {}  # share of samples with that family's V < tol


class Evaluation(BaseModel):
    """What one checkpoint of a training run measured."""

    model_config = ConfigDict(extra="forbid", ser_json_inf_nan="constants")

    epoch: int
    step: int
    lr: float
    val_loss: float
    buckets: list[NoiseBucket] = []
    held_out: HeldOutCheck | None = None


class CheckpointMeta(BaseModel):
    """Everything a checkpoint's tensors need to be used, and how they were made."""

    model_config = ConfigDict(extra="forbid", ser_json_inf_nan="constants")

    @model_validator(mode="before")
    @classmethod
    def _from_format_1(cls, data: Any) -> Any:
        """Format 1 had no prediction type: its models predict eps (the paper's)."""
        if isinstance(data, dict) and data.get("format_version", 1) < 2:
            schedule = data.get("schedule")
            if isinstance(schedule, dict) and "prediction_type" not in schedule:
                data = {**data, "schedule": {**schedule, "prediction_type": "epsilon"}}
        return data

    format_version: int = FORMAT_VERSION
    role: Literal["best", "last", "saved", "mu_gt"]
    generator: str
    problem: str
    problem_settings: dict[str, Any]
    n: int
    k: int
    normaliser: MinMaxNormaliser
    network: NetworkSettings
    schedule: ScheduleSettings
    training: dict[str, Any]
    parameters: int
    dataset_fingerprint: str
    dataset_rows: int
    versions: dict[str, str]
    epochs_done: int
    steps_done: int
    best_val_loss: float | None = None
    best_epoch: int | None = None
    val_history: list[float] = []
    history: list[Evaluation] = []
    command: str = ""
    created: str
    weights_sha256: str = ""
    meta_sha256: str = ""
    state: dict[str, float] = {}

    @model_validator(mode="after")
    def _normaliser_fits(self) -> CheckpointMeta:
        """The normaliser must have n finite ranges for x and k for y, each low < high."""
        norm = self.normaliser
        for name, low, high, size in (("x", norm.x_low, norm.x_high, self.n),
                                      ("y", norm.y_low, norm.y_high, self.k)):
            if len(low) != size or len(high) != size:
                raise ValueError(f"its normaliser has {len(low)}/{len(high)} {name} ranges for "
                                 f"{size} entries")
            values = [*low, *high]
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"its normaliser's {name} ranges are not finite")
            if any(lo >= hi for lo, hi in zip(low, high, strict=True)):
                raise ValueError(f"its normaliser has an empty {name} range")
        return self

    def content_digest(self) -> str:
        """SHA-256 of this metadata without its two checksums (format 2 and later)."""
        return _digest(self.model_dump(mode="json"))


def _digest(content: dict[str, Any]) -> str:
    """SHA-256 of metadata as JSON, without its two checksums."""
    kept = {k: v for k, v in content.items() if k not in ("weights_sha256", "meta_sha256")}
    return hashlib.sha256(json.dumps(kept, sort_keys=True).encode()).hexdigest()


def resolve(path: str | Path) -> Path:
    """The weights file meant by ``path``: itself, its .json twin, or a run's best checkpoint."""
    path = Path(path)
    if path.is_dir():
        return path / f"best{SUFFIX}"
    return path.with_suffix(SUFFIX) if path.suffix == ".json" else path


def meta_path(path: Path) -> Path:
    return path.with_suffix(".json")


def tensor_digest(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 over the names, dtypes, shapes and bytes of the tensors, in name order."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        tensor = tensors[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.view(-1).view(dtype=_byte_dtype()).numpy().tobytes())
    return digest.hexdigest()


def _byte_dtype() -> Any:
    import torch

    return torch.uint8


def save(path: Path, tensors: dict[str, torch.Tensor], meta: CheckpointMeta) -> None:
    """Write both files through temporary files and renames (a kill leaves the old pair)."""
    from safetensors.torch import save as to_bytes

    tensors = {name: t.detach().cpu().contiguous() for name, t in tensors.items()}
    meta = meta.model_copy(update={"format_version": FORMAT_VERSION,
                                   "weights_sha256": tensor_digest(tensors)})
    meta = meta.model_copy(update={"meta_sha256": meta.content_digest()})
    path.parent.mkdir(parents=True, exist_ok=True)
    weights_tmp = write_temp(path, to_bytes(tensors))
    json_tmp = write_temp(meta_path(path), meta.model_dump_json(indent=2).encode())
    os.replace(weights_tmp, path)
    os.replace(json_tmp, meta_path(path))


def read_meta(path: Path) -> CheckpointMeta:
    """The metadata of the checkpoint ``path``, without reading its tensors."""
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    file = meta_path(path)
    if not file.is_file():
        raise CheckpointError(f"checkpoint {path} has no metadata file {file.name}")
    try:
        text = file.read_text()
        meta = CheckpointMeta.model_validate_json(text)
    except ValidationError as err:
        raise CheckpointError(f"checkpoint metadata {file} is corrupt: "
                              f"{validation_message(err)}") from None
    except (ValueError, UnicodeDecodeError, OSError) as err:
        first = str(err).splitlines()[0]
        raise CheckpointError(f"checkpoint metadata {file} is corrupt: {first}") from None
    if meta.format_version > FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {path} has format {meta.format_version}; this "
                              f"trajbench reads formats up to {FORMAT_VERSION} (upgrade it)")
    # The checksum covers the file as written: a setting added to this version since (read
    # with its default) must not make an older checkpoint look edited.
    if meta.format_version >= 2 and meta.meta_sha256 not in (_digest(json.loads(text)),
                                                             meta.content_digest()):
        raise CheckpointError(f"checkpoint metadata {file} is corrupt: its content does not "
                              "match its checksum (edited by hand?)")
    return meta


def read(path: Path) -> tuple[dict[str, torch.Tensor], CheckpointMeta]:
    """Tensors and metadata of the checkpoint ``path``; CheckpointError if either is damaged."""
    from safetensors import SafetensorError
    from safetensors.torch import load as from_bytes

    meta = read_meta(path)
    try:
        tensors = from_bytes(path.read_bytes())
    except (SafetensorError, ValueError, OSError) as err:
        raise CheckpointError(f"checkpoint {path} is corrupt: {err}") from None
    if tensor_digest(tensors) != meta.weights_sha256:
        raise CheckpointError(f"checkpoint {path} is corrupt: its tensors do not match the "
                              f"checksum in {meta_path(path).name}")
    return tensors, meta


def mismatch(meta: CheckpointMeta, problem: Problem, generator: str | None = None) -> str | None:
    """Why the checkpoint cannot serve ``problem`` (and ``generator``), or None."""
    if meta.problem != problem.name:
        return f"it was trained for '{meta.problem}', not '{problem.name}'"
    if generator is not None and meta.generator != generator:
        return f"it was trained by generator '{meta.generator}', not '{generator}'"
    ours = json.loads(problem.settings.model_dump_json())
    try:
        theirs = json.loads(type(problem.settings)(**meta.problem_settings).model_dump_json())
    except ValidationError:
        theirs = meta.problem_settings
    differ = [key for key in sorted(set(ours) | set(theirs)) if ours.get(key) != theirs.get(key)]
    if differ:
        pairs = ", ".join(f"{key}={theirs.get(key)} (here {ours.get(key)})" for key in differ)
        return f"it was trained with other '{problem.name}' settings: {pairs}"
    if (meta.n, meta.k) != (problem.n, problem.k):
        return (f"it was trained for x in R^{meta.n}, y in R^{meta.k}; this problem has "
                f"R^{problem.n}, R^{problem.k}")
    return None
