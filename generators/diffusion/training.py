"""The training loop: Adam, an EMA of the weights, gradient clipping, a validation split,
the best checkpoint kept, and resume from the last checkpoint (Sec. 4 as the authors ran it:
lr 8e-5, betas (0.9, 0.99), EMA 0.995, clip 1.0, 90/10 split), plus an optional learning-rate
warm-up and cosine decay, a step budget, and at every checkpoint the measurements of
:mod:`.evaluation` (validation per noise level, a held-out sampling check), stored in the
checkpoint's ``history``.

A run directory holds ``best.safetensors`` (EMA weights: what sampling uses), ``last.safetensors``
(network, EMA and optimiser state: what ``--resume`` continues from), each with its ``.json``,
and for the constraint-aware loss ``mu_gt.safetensors``, the precomputed mu_GT table. Every
random draw of epoch e comes from a generator seeded by (seed, e), so a resumed run takes the
same steps as one that was never interrupted.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from bench.errors import BenchError, OutputError
from bench.io import writing_folder
from bench.problem import Problem
from bench.symmetry import group as symmetry_group
from generators.diffusion import checkpoint, losses
from generators.diffusion.augment import Augmenter, fit_normaliser
from generators.diffusion.evaluation import HeldOutSet, noise_buckets
from generators.diffusion.model import DiffusionModel, chunk_seed, ema_tensors, resolve_device
from generators.diffusion.mu_gt import MuGTTable
from generators.diffusion.networks import build_network, parameter_count
from generators.diffusion.normaliser import MinMaxNormaliser
from generators.diffusion.run_folder import BEST, LAST, MU_GT, failed_write, resume_point
from generators.diffusion.schedule import NoiseSchedule
from generators.diffusion.settings import (
    ConstrainedTrainSettings,
    DiffusionSettings,
    TrainSettings,
)
from generators.violation_gradient import compiled_violation, native_violation

_MIN_STEPS_APART = 100  # optimiser steps between two evaluations when checkpoint_every is None
_INIT, _EPOCH, _VALIDATION, _MU_GT, _SPLIT = range(5)


@dataclass
class TrainProgress:
    """What the progress bar shows; ``phase`` is "mu_gt", "step" or "epoch"."""

    phase: Literal["mu_gt", "step", "epoch"]
    epoch: int = 0
    epochs: int = 0
    step: int = 0
    steps: int = 0
    l_diff: float = math.nan
    l_vio: float = math.nan
    ratio: float = math.nan
    val_loss: float = math.nan
    best_val_loss: float = math.nan  # the kept checkpoint's validation loss
    held_out_v: float = math.nan
    held_out_feasible: float = math.nan
    step_total: int = 0  # optimiser steps done in the run
    steps_total: int = 0  # optimiser steps planned


def seed_of(seed: int, *words: int) -> int:
    return chunk_seed(seed, int(np.random.SeedSequence(list(words)).generate_state(1)[0]))


def best_per_problem(dataset: Any) -> Any:
    """``dataset`` with only the lowest-objective kept solution of each problem (ties: the
    first start), in the dataset's order (``train.solutions=best``)."""
    order = np.lexsort((dataset.objective, dataset.problem_index))
    first = np.ones(len(order), bool)
    first[1:] = dataset.problem_index[order][1:] != dataset.problem_index[order][:-1]
    keep = np.sort(order[first])
    return dataclasses.replace(dataset, x=dataset.x[keep], y=dataset.y[keep],
                               problem_index=dataset.problem_index[keep],
                               objective=dataset.objective[keep],
                               solve_time_s=dataset.solve_time_s[keep])


def split(rows: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, validation) row indices: a seeded random split by rows, as the authors did."""
    if rows < 2:
        raise BenchError(f"the dataset has {rows} kept row(s); training needs at least 2")
    order = np.random.default_rng(seed_of(seed, _SPLIT)).permutation(rows)
    n_val = min(max(1, round(val_fraction * rows)), rows - 1)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


class _Autocast(nn.Module):
    """The network under CUDA autocast, returning float32."""

    def __init__(self, network: nn.Module, dtype: torch.dtype) -> None:
        super().__init__()
        self.network, self.dtype = network, dtype

    def forward(self, *args: torch.Tensor) -> torch.Tensor:
        with torch.autocast("cuda", dtype=self.dtype):
            return self.network(*args).float()


@torch.no_grad()
def ema_update(ema: nn.Module, network: nn.Module, decay: float) -> None:
    """theta_ema <- decay theta_ema + (1 - decay) theta."""
    for averaged, current in zip(ema.parameters(), network.parameters(), strict=True):
        averaged.lerp_(current, 1.0 - decay)


def ema_decay_at(step: int, decay: float) -> float:
    """The EMA decay after ``step`` updates, warmed up as (1 + step) / (10 + step)."""
    return min(decay, (1.0 + step) / (10.0 + step))


def lr_at(step: int, total: int, settings: TrainSettings) -> float:
    """The learning rate of step ``step`` (0-based) of ``total``: linear warm-up, then constant
    or a cosine decay to 0 at the last step."""
    warmup = settings.warmup_steps
    if step < warmup:
        return settings.lr * (step + 1) / warmup
    if settings.lr_schedule == "constant":
        return settings.lr
    span = max(total - warmup, 1)
    return settings.lr * 0.5 * (1.0 + math.cos(math.pi * min(step - warmup, span) / span))


def planned_steps(settings: TrainSettings, steps_per_epoch: int) -> tuple[int, int]:
    """(optimiser steps, epochs) of a run: ``steps`` if set, else ``epochs`` full epochs."""
    if settings.steps is not None:
        return settings.steps, -(-settings.steps // steps_per_epoch)
    return settings.epochs * steps_per_epoch, settings.epochs


class Trainer:
    """One training run of a diffusion generator into the directory ``out``."""

    def __init__(self, problem: Problem, dataset: Any, settings: TrainSettings, out: Path,
                 generator: str, on_progress: Callable[[TrainProgress], None] | None = None,
                 command: str = "") -> None:
        if settings.solutions == "best":
            dataset = best_per_problem(dataset)
        self.problem, self.dataset, self.settings = problem, dataset, settings
        self._compiled_violation: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None
        self._family_weights: tuple[torch.Tensor, torch.Tensor] | None = None
        self.out, self.generator, self.command = Path(out), generator, command
        self.on_progress = on_progress or (lambda progress: None)
        self.hybrid = isinstance(settings, ConstrainedTrainSettings)
        self.device = resolve_device(settings.device)
        self.fingerprint = dataset.fingerprint
        self.augmenter: Augmenter | None = None
        self.state_scale: torch.Tensor | None = None

    # ---- set-up ------------------------------------------------------------------------
    def _prepare(self, resume: bool) -> checkpoint.CheckpointMeta | None:
        return resume_point(self.out, resume, self._check_resumable)

    def _check_resumable(self, meta: checkpoint.CheckpointMeta) -> None:
        reason = checkpoint.mismatch(meta, self.problem, self.generator)
        if reason:
            raise BenchError(f"cannot resume {self.out}: {reason}")
        if meta.dataset_fingerprint != self.fingerprint:
            raise BenchError(f"cannot resume {self.out}: it was trained on other data "
                             f"(fingerprint {meta.dataset_fingerprint}, this data "
                             f"{self.fingerprint})")
        # may change on resume: they do not change the optimisation's path
        free = {"epochs", "device", "checkpoint_every", "weights_dtype", "select_best_by"}
        ours = self.settings.model_dump(mode="json", exclude=free)
        recorded = self.settings.as_recorded(meta.training)
        try:  # as this version reads them: a setting added since takes its default (or the
            # value the run had before the setting existed, where its default changed)
            theirs = type(self.settings)(**recorded).model_dump(mode="json", exclude=free)
        except (TypeError, ValueError):  # pydantic's ValidationError is a ValueError
            theirs = {k: v for k, v in recorded.items() if k not in free}
        differ = sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))
        if differ:
            raise BenchError(f"cannot resume {self.out}: training settings differ "
                             f"({', '.join(differ)}); only {', '.join(sorted(free))} may change")

    def _tensors(self, normaliser: MinMaxNormaliser) -> None:
        def as_tensor(values: np.ndarray) -> torch.Tensor:
            return torch.tensor(np.asarray(values, dtype=np.float32), device=self.device)

        self.x0 = as_tensor(normaliser.normalise_x(np.asarray(self.dataset.x, np.float64)))
        self.y = as_tensor(normaliser.normalise_y(np.asarray(self.dataset.y, np.float64)))
        self.y_raw = as_tensor(self.dataset.y)

    def states(self, x: torch.Tensor, y_raw: torch.Tensor) -> torch.Tensor:
        """The rollout of unnormalise(x) for x in [-1, 1], each state component divided by its
        spread over the training rollouts (the state term of the loss)."""
        x_raw = self.normaliser.unnormalise_x(x.float())
        return self.problem.rollout(x_raw, y_raw.float()) / self.state_scale

    def _state_scale(self) -> torch.Tensor | None:
        """Each state component's standard deviation over the nodes of the training rows'
        rollouts (floored), or None when the state term is off."""
        if self.settings.state_loss_weight <= 0.0:
            return None
        states = np.asarray(self.problem.rollout(np.asarray(self.dataset.x, np.float64),
                                                 np.asarray(self.dataset.y, np.float64)))
        if states.ndim != 3 or not np.all(np.isfinite(states)):
            raise BenchError(f"state_loss_weight needs finite rollouts of shape (B, N+1, nx); "
                             f"{self.problem.name}'s rollout of the dataset gave "
                             f"{states.shape}" + ("" if np.all(np.isfinite(states))
                                                   else " with non-finite states"))
        spread = states.reshape(-1, states.shape[-1]).std(axis=0)
        spread = np.maximum(spread, 1e-6 * max(float(spread.max()), 1.0))
        return torch.tensor(spread, dtype=torch.float32, device=self.device)

    def violation(self, x: torch.Tensor, y_raw: torch.Tensor) -> torch.Tensor:
        """V(unnormalise(x), y) in float32 for x in [-1, 1], each family's terms weighted by
        ``violation_weights`` where it names any."""
        x_raw = self.normaliser.unnormalise_x(x.float())
        if self._compiled_violation is not None:
            return self._compiled_violation(x_raw, y_raw.float())
        if self._family_weights is not None:
            _, ineq, eq = self.problem.evaluate(x_raw, y_raw.float())
            return self.problem.violation_of(ineq, eq, weights=self._family_weights)
        return self.problem.violation(x_raw, y_raw.float())

    def _weigh_families(self) -> None:
        """``violation_weights`` as a weight per row of g and h (None when it names none);
        an unknown family, or weights with a compiled or native V, is one clear error."""
        self._family_weights = None
        weights = getattr(self.settings, "violation_weights", {})
        if not (self.hybrid and weights):
            return
        if self.settings.compile_violation or self.settings.native_violation:
            raise BenchError("violation_weights works with the plain batched V only; drop "
                             "compile_violation / native_violation")
        try:
            rows = self.problem.family_weights(weights)
        except ValueError as exc:
            raise BenchError(f"violation_weights: {exc}") from None
        self._family_weights = tuple(torch.tensor(w, dtype=torch.float32, device=self.device)
                                     for w in rows)

    def _compile_violation(self) -> None:
        """With ``compile_violation``: V through
        :func:`generators.violation_gradient.compiled_violation` (every input here is finite
        and of the right shape; dynamic shapes, so the varying number of scored rows compiles
        once). With ``native_violation``: V and its gradient from
        :func:`generators.violation_gradient.native_violation`."""
        self._compiled_violation = None
        if self.hybrid and getattr(self.settings, "native_violation", False):
            self._compiled_violation = native_violation(self.problem)
            return
        if not (self.hybrid and getattr(self.settings, "compile_violation", False)):
            return
        compiled = compiled_violation(self.problem)
        self._compiled_violation = lambda x, y: compiled(x, y)[0]

    def _mu_gt_table(self, resume: bool) -> MuGTTable:
        settings: ConstrainedTrainSettings = self.settings  # type: ignore[assignment]
        path = self.out / MU_GT
        if resume and path.is_file():
            tensors, meta = checkpoint.read(path)
            if meta.dataset_fingerprint == self.fingerprint:
                return MuGTTable(tensors["grid"].to(self.device),
                                 tensors["values"].to(self.device), settings.mu_gt_floor)
        generator = torch.Generator(self.device).manual_seed(seed_of(settings.seed, _MU_GT))
        table = MuGTTable.compute(
            self.schedule, self.violation, self.x0, self.y_raw, settings.k_max,
            settings.mu_gt_grid, settings.mu_gt_draws, settings.mu_gt_floor, generator,
            on_progress=lambda done, total: self.on_progress(
                TrainProgress("mu_gt", step=done, steps=total)))
        checkpoint.save(path, {"grid": table.grid, "values": table.values},
                        self._meta("mu_gt", 0, 0, None, []))
        return table

    def _build(self, meta: checkpoint.CheckpointMeta | None) -> None:
        s = self.settings
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed_of(s.seed, _INIT))
            self.network = build_network(s.network, self.problem.n, self.problem.k)
        self.network.to(self.device)
        self.ema = copy.deepcopy(self.network).requires_grad_(False)
        self.optimiser = torch.optim.Adam(self.network.parameters(), lr=s.lr, betas=s.betas)
        use_amp = self.device.type == "cuda" and s.precision != "fp32"
        dtype = torch.bfloat16 if s.precision == "bf16" else torch.float16
        self.forward = _Autocast(self.network, dtype) if use_amp else self.network
        self.scaler = (torch.amp.GradScaler("cuda") if use_amp and s.precision == "fp16"
                       else None)
        if meta is not None:
            tensors, _ = checkpoint.read(self.out / LAST)
            self._restore(tensors, meta)

    # ---- checkpoints -------------------------------------------------------------------
    def _meta(self, role: str, epochs: int, steps: int, best_epoch: int | None,
              history: list[checkpoint.Evaluation]) -> checkpoint.CheckpointMeta:
        from bench.provenance import library_versions

        versions = library_versions(("diffusers", "safetensors"))
        return checkpoint.CheckpointMeta(
            role=role, generator=self.generator, problem=self.problem.name,
            problem_settings=self.problem.settings.model_dump(mode="json"),
            n=self.problem.n, k=self.problem.k, normaliser=self.normaliser,
            network=self.settings.network, schedule=self.settings.schedule,
            training=self.settings.model_dump(mode="json"),
            parameters=parameter_count(self.network),
            dataset_fingerprint=self.fingerprint, dataset_rows=len(self.dataset.x),
            versions=versions, epochs_done=epochs, steps_done=steps,
            best_val_loss=next((e.val_loss for e in history if e.epoch == best_epoch), None),
            best_epoch=best_epoch, history=history, command=self.command,
            created=datetime.now(UTC).isoformat(timespec="seconds"),
            state={"scaler_scale": float(self.scaler.get_scale())} if self.scaler else {})

    def _best_tensors(self) -> dict[str, torch.Tensor]:
        dtype = torch.float16 if self.settings.weights_dtype == "float16" else torch.float32
        return ema_tensors(self.ema, dtype)

    def _last_tensors(self) -> dict[str, torch.Tensor]:
        tensors = ema_tensors(self.ema)
        tensors.update({f"model.{k}": v for k, v in self.network.state_dict().items()})
        for i, state in self.optimiser.state_dict()["state"].items():
            for key, value in state.items():
                tensors[f"optim.{i}.{key}"] = torch.as_tensor(value)
        return tensors

    def _restore(self, tensors: dict[str, torch.Tensor], meta: checkpoint.CheckpointMeta) -> None:
        def part(prefix: str) -> dict[str, torch.Tensor]:
            return {k.removeprefix(prefix): v for k, v in tensors.items() if k.startswith(prefix)}

        self.network.load_state_dict(part("model."))
        self.ema.load_state_dict(part("ema."))
        state: dict[int, dict[str, torch.Tensor]] = {}
        for key, value in part("optim.").items():
            index, name = key.split(".", 1)
            state.setdefault(int(index), {})[name] = value.to(self.device)
        for entry in state.values():  # Adam keeps its step count on the CPU
            if "step" in entry:
                entry["step"] = entry["step"].cpu()
        groups = self.optimiser.state_dict()["param_groups"]
        self.optimiser.load_state_dict({"state": state, "param_groups": groups})
        if self.scaler is not None and "scaler_scale" in meta.state:
            self.scaler.update(meta.state["scaler_scale"])

    # ---- the loop ----------------------------------------------------------------------
    def _loss(self, network: nn.Module, rows: torch.Tensor, generator: torch.Generator,
              augment: bool = False) -> losses.LossTerms:
        """The loss on the rows ``rows``; with ``augment`` (training steps under
        ``train.augment``), each row first mapped by a random symmetry."""
        s = self.settings
        x0, y, y_raw = self.x0[rows], self.y[rows], self.y_raw[rows]
        if augment and self.augmenter is not None:
            x0, y, y_raw = self.augmenter(self.augmenter.draw(len(rows), generator),
                                          x0, y, y_raw)
        state: dict[str, Any] = {}
        if self.state_scale is not None:
            state = {"states": lambda x: self.states(x, y_raw),
                     "state_weight": s.state_loss_weight}
        if not self.hybrid:
            noise = losses.draw_noise(len(rows), self.problem.n, self.schedule.num_steps,
                                      s.p_uncond, generator, self.device)
            return losses.vanilla_loss(network, self.schedule, x0, y, noise, **state)
        c: ConstrainedTrainSettings = s  # type: ignore[assignment]
        noise = losses.draw_noise(len(rows), self.problem.n, self.schedule.num_steps,
                                  c.p_uncond, generator, self.device, k_max=c.k_max,
                                  violation_rows=c.violation_rows)
        # mu_GT of the row itself: V and the (isotropic) noise are unchanged by a symmetry
        return losses.hybrid_loss(
            network, self.schedule, x0, y, noise,
            violation=lambda x, scored: self.violation(x, y_raw[scored]),
            mu_gt=lambda scored, t: self.mu_gt(rows[scored], t), lambda_vio=c.lambda_vio,
            on=c.violation_on, **state)

    def train_step(self, rows: torch.Tensor, generator: torch.Generator, step: int,
                   lr: float | None = None) -> losses.LossTerms:
        """One optimiser step on the training rows ``rows``; ``step`` counts earlier steps.

        A non-finite loss stops the run with one clear error (a learning rate too large, say)
        before it can reach the weights or a checkpoint.
        """
        if lr is not None:
            for group in self.optimiser.param_groups:
                group["lr"] = lr
        terms = self._loss(self.forward, rows, generator, augment=True)
        if not torch.isfinite(terms.total):
            raise BenchError(f"training diverged: the loss is {float(terms.total)} at step "
                             f"{step + 1} (lr {lr if lr is not None else self.settings.lr:g}); "
                             "lower lr or raise warmup_steps")
        self.optimiser.zero_grad(set_to_none=True)
        if self.scaler is not None:
            self.scaler.scale(terms.total).backward()
            self.scaler.unscale_(self.optimiser)
            nn.utils.clip_grad_norm_(self.network.parameters(), self.settings.grad_clip)
            self.scaler.step(self.optimiser)
            self.scaler.update()
        else:
            terms.total.backward()
            nn.utils.clip_grad_norm_(self.network.parameters(), self.settings.grad_clip)
            self.optimiser.step()
        ema_update(self.ema, self.network, ema_decay_at(step, self.settings.ema_decay))
        return terms

    @torch.no_grad()
    def validate(self) -> tuple[float, list[checkpoint.NoiseBucket]]:
        """The loss of the EMA weights on the validation rows (the same noise every time), and
        L_diff and the predicted x_0's error per noise-level bucket."""
        generator = torch.Generator(self.device).manual_seed(
            seed_of(self.settings.seed, _VALIDATION))
        total, count = 0.0, 0
        t, per_row, x0_error = [], [], []
        for start in range(0, len(self.val_rows), self.settings.batch_size):
            rows = self.val_rows[start:start + self.settings.batch_size]
            terms = self._loss(self.ema, rows, generator)
            total += float(terms.total) * len(rows)
            count += len(rows)
            t.append(terms.t)
            per_row.append(terms.per_row)
            x0_error.append(terms.x0_error)
        buckets = noise_buckets(torch.cat(t), torch.cat(per_row), torch.cat(x0_error),
                                self.schedule.num_steps, self.settings.noise_buckets)
        return total / count, buckets

    def validation_loss(self) -> float:
        return self.validate()[0]

    def held_out_check(self) -> checkpoint.HeldOutCheck | None:
        """V of the EMA model's samples for the fixed validation-stream problems."""
        if self.held_out is None:
            return None
        model = DiffusionModel(self.ema, self.normaliser, self.settings.network,
                               self.settings.schedule)
        sampling = DiffusionSettings(sampler=self.settings.held_out_sampler,
                                     steps=self.settings.held_out_steps,
                                     device=self.settings.device)
        was_training = self.ema.training
        self.ema.eval()
        try:
            return self.held_out.check(model, sampling, seed=seed_of(self.settings.seed,
                                                                     _VALIDATION))
        finally:
            self.ema.train(was_training)

    def evaluate(self, epoch: int, step: int, lr: float) -> checkpoint.Evaluation:
        val, buckets = self.validate()
        return checkpoint.Evaluation(epoch=epoch, step=step, lr=lr, val_loss=val,
                                     buckets=buckets, held_out=self.held_out_check())

    def _score(self, evaluation: checkpoint.Evaluation) -> float:
        """What the best checkpoint minimises (``select_best_by``)."""
        if self.settings.select_best_by == "last":
            return -float(evaluation.step)
        if self.settings.select_best_by == "held_out_violation" and evaluation.held_out:
            return evaluation.held_out.v_mean
        return evaluation.val_loss

    def setup(self, resume: bool = False) -> checkpoint.CheckpointMeta | None:
        """Everything before the first step: data on the device, split, network, mu_GT."""
        s = self.settings
        self._weigh_families()
        meta = self._prepare(resume)
        self.schedule = NoiseSchedule(s.schedule, self.device)
        elements = symmetry_group(self.problem) if s.augment else []
        if meta is not None:
            self.normaliser = meta.normaliser
        elif len(elements) > 1:
            self.normaliser = fit_normaliser(self.dataset.x, self.dataset.y, elements)
        else:
            self.normaliser = MinMaxNormaliser.fit(self.dataset.x, self.dataset.y)
        self._tensors(self.normaliser)
        self.state_scale = self._state_scale()
        self.augmenter = (Augmenter(elements, self.normaliser, self.device)
                          if len(elements) > 1 else None)
        train_rows, val_rows = split(len(self.dataset.x), s.val_fraction, s.seed)
        self.train_rows = torch.as_tensor(train_rows, device=self.device)
        self.val_rows = torch.as_tensor(val_rows, device=self.device)
        self.held_out = (HeldOutSet(self.problem, s.held_out_problems, s.held_out_samples)
                         if s.held_out_problems else None)
        self._build(meta)
        self._compile_violation()
        if self.hybrid:
            self.mu_gt = self._mu_gt_table(resume)
        return meta

    def run(self, resume: bool = False) -> Path:
        """Train for the planned steps and return the best checkpoint's path; the run
        directory is this process's while it trains (a second training into it is refused),
        and one this call made is removed again if the run fails before writing to it."""
        with writing_folder(self.out, "--out"):
            try:
                return self._run(resume)
            except OutputError as err:
                raise failed_write(self.out, err) from None

    def _run(self, resume: bool) -> Path:
        s = self.settings
        meta = self.setup(resume)
        epoch = meta.epochs_done if meta else 0
        step = meta.steps_done if meta else 0
        best_epoch = meta.best_epoch if meta else None
        history = list(meta.history) if meta else []
        best = min((self._score(e) for e in history if e.epoch == best_epoch), default=None)
        # the kept checkpoint's validation loss, for the progress bar (its score, under
        # select_best_by=last, is minus its step)
        kept = next((e.val_loss for e in history if e.epoch == best_epoch), None)
        per_epoch = -(-len(self.train_rows) // s.batch_size)
        total, epochs = planned_steps(s, per_epoch)
        # 20 evaluations over the run, but none closer than _MIN_STEPS_APART steps: each
        # costs seconds (the held-out check samples DDPM-500), which dwarfed a short run
        every = s.checkpoint_every or max(1, epochs // 20, -(-_MIN_STEPS_APART // per_epoch))
        while step < total:
            generator = torch.Generator(self.device).manual_seed(seed_of(s.seed, _EPOCH, epoch))
            order = torch.randperm(len(self.train_rows), generator=generator,
                                   device=self.device)
            sums, count = np.zeros(3), 0
            self.network.train()
            for start in range(0, len(order), s.batch_size):
                if step >= total:
                    break
                rows = self.train_rows[order[start:start + s.batch_size]]
                lr = lr_at(step, total, s)
                terms = self.train_step(rows, generator, step, lr)
                step, count = step + 1, count + 1
                sums += [float(terms.diffusion), float(terms.violation), float(terms.ratio)]
                self.on_progress(TrainProgress("step", epoch + 1, epochs, count, per_epoch,
                                               *(sums / count), best_val_loss=_nan(kept),
                                               step_total=step, steps_total=total))
            epoch += 1
            if epoch % every and step < total:
                continue
            evaluation = self.evaluate(epoch, step, lr_at(step - 1, total, s))
            history.append(evaluation)
            score = self._score(evaluation)
            if best is None or score < best:
                best, best_epoch, kept = score, epoch, evaluation.val_loss
                checkpoint.save(self.out / BEST, self._best_tensors(),
                                self._meta("best", epoch, step, best_epoch, history))
            checkpoint.save(self.out / LAST, self._last_tensors(),
                            self._meta("last", epoch, step, best_epoch, history))
            held = evaluation.held_out
            self.on_progress(TrainProgress(
                "epoch", epoch, epochs, count, per_epoch, *(sums / max(count, 1)),
                val_loss=evaluation.val_loss, best_val_loss=_nan(kept),
                held_out_v=held.v_mean if held else math.nan,
                held_out_feasible=held.feasible_permille if held else math.nan,
                step_total=step, steps_total=total))
        if history and best_epoch != history[-1].epoch and s.select_best_by == "last":
            # a finished run resumed to keep its last checkpoint: the weights of LAST are
            # those of its final evaluation, now the best
            best_epoch = history[-1].epoch
            checkpoint.save(self.out / BEST, self._best_tensors(),
                            self._meta("best", epoch, step, best_epoch, history))
            checkpoint.save(self.out / LAST, self._last_tensors(),
                            self._meta("last", epoch, step, best_epoch, history))
        return self.out / BEST


def _nan(value: float | None) -> float:
    return math.nan if value is None else value


def train(problem: Problem, dataset: Any, settings: TrainSettings, out: Path, generator: str,
          resume: bool = False, on_progress: Callable[[TrainProgress], None] | None = None,
          command: str = "") -> DiffusionModel:
    """Run :class:`Trainer` and return the best model (EMA weights), loaded from its file."""
    trainer = Trainer(problem, dataset, settings, out, generator, on_progress, command)
    best = trainer.run(resume)
    return DiffusionModel.from_checkpoint(best, trainer.device)
