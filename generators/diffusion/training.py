"""The training loop: Adam, an EMA of the weights, gradient clipping, a validation split,
the best checkpoint kept, and resume from the last checkpoint (Sec. 4 as the authors ran it:
lr 8e-5, betas (0.9, 0.99), EMA 0.995, clip 1.0, 90/10 split), plus an optional learning-rate
warm-up and cosine decay, a step budget, and at every checkpoint the measurements of
:mod:`.evaluation` (validation per noise level, a held-out sampling check), stored in the
checkpoint's ``history``. The loss is an object the generator class chooses
(:class:`.objectives.TrainingLoss`); the loop calls it and knows nothing of its terms.

A run directory holds ``best.safetensors`` (EMA weights: what sampling uses), ``last.safetensors``
(network, EMA and optimiser state: what ``--resume`` continues from), each with its ``.json``,
and what the loss caches there (the constraint-aware loss: ``mu_gt.safetensors``, the
precomputed mu_GT table). Every random draw of epoch e comes from a generator seeded by
(seed, e) (:mod:`.loop`), so a resumed run takes the same steps as one that was never
interrupted.

Every ``best`` and ``last`` checkpoint records what the run cost so far (:mod:`.cost_clock`).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from bench.errors import BenchError, OutputError
from bench.io import writing_folder
from bench.problem import Problem
from bench.symmetry import group as symmetry_group
from generators.diffusion import checkpoint, loop, losses
from generators.diffusion.augment import Augmenter, fit_normaliser
from generators.diffusion.cost_clock import CostClock, charge_best
from generators.diffusion.evaluation import HeldOutSet, noise_buckets
from generators.diffusion.loop import TrainProgress, best_per_problem, seed_of
from generators.diffusion.model import DiffusionModel, ema_tensors, resolve_device
from generators.diffusion.networks import build_network, parameter_count
from generators.diffusion.normaliser import MinMaxNormaliser
from generators.diffusion.objectives import Batch, TrainingLoss, loss_for
from generators.diffusion.run_folder import (
    BEST,
    LAST,
    check_resumable,
    failed_write,
    last_tensors,
    restore_last,
    resume_point,
)
from generators.diffusion.schedule import NoiseSchedule
from generators.diffusion.settings import DiffusionSettings, TrainSettings
from generators.diffusion.state_term import StateTerm

_MIN_STEPS_APART = 100  # optimiser steps between two evaluations when checkpoint_every is None


class Trainer:
    """One training run of a diffusion generator into the directory ``out``, with the loss
    ``loss`` (made for ``settings``; without one, :func:`.objectives.loss_for` chooses).
    What a loss builds at set-up (the constraint-aware loss's mu_GT table, say) is the loss's:
    ``trainer.loss.mu_gt``."""

    def __init__(self, problem: Problem, dataset: Any, settings: TrainSettings, out: Path,
                 generator: str, on_progress: Callable[[TrainProgress], None] | None = None,
                 command: str = "", loss: TrainingLoss | None = None) -> None:
        if settings.solutions == "best":
            dataset = best_per_problem(dataset)
        self.loss = loss_for(settings) if loss is None else loss
        if self.loss.settings != settings:
            raise ValueError("the loss was made for other training settings than the trainer's")
        self.problem, self.dataset, self.settings = problem, dataset, settings
        self.out, self.generator, self.command = Path(out), generator, command
        self.on_progress = on_progress or (lambda progress: None)
        self.device = resolve_device(settings.device)
        self.fingerprint = dataset.fingerprint
        self.augmenter: Augmenter | None = None
        self.state_term: StateTerm | None = None  # the loss's state term, when it is on
        self._clock: CostClock | None = None  # while run() trains
        self._last_cost: checkpoint.TrainingCost | None = None  # of the last ``last`` saved

    # ---- set-up ------------------------------------------------------------------------
    def _prepare(self, resume: bool) -> checkpoint.CheckpointMeta | None:
        return resume_point(self.out, resume, lambda meta: check_resumable(
            self.out, meta, self.problem, self.generator, self.fingerprint, self.settings))

    def _tensors(self, normaliser: MinMaxNormaliser) -> None:
        def as_tensor(values: np.ndarray) -> torch.Tensor:
            return torch.tensor(np.asarray(values, dtype=np.float32), device=self.device)

        self.x0 = as_tensor(normaliser.normalise_x(np.asarray(self.dataset.x, np.float64)))
        self.y = as_tensor(normaliser.normalise_y(np.asarray(self.dataset.y, np.float64)))
        self.y_raw = as_tensor(self.dataset.y)

    def violation(self, x: torch.Tensor, y_raw: torch.Tensor) -> torch.Tensor:
        """V(unnormalise(x), y) in float32 for x in [-1, 1], as the loss scores it
        (:meth:`.objectives.TrainingLoss.violation`)."""
        return self.loss.violation(self.problem, self.normaliser.unnormalise_x(x.float()),
                                   y_raw.float())

    def _build(self, meta: checkpoint.CheckpointMeta | None) -> None:
        s = self.settings
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed_of(s.seed, loop.INIT))
            self.network = build_network(s.network, self.problem.n, self.problem.k)
        self.network.to(self.device)
        self.ema = copy.deepcopy(self.network).requires_grad_(False)
        self.optimiser = torch.optim.Adam(self.network.parameters(), lr=s.lr, betas=s.betas)
        use_amp = self.device.type == "cuda" and s.precision != "fp32"
        dtype = torch.bfloat16 if s.precision == "bf16" else torch.float16
        self.forward = loop.Autocast(self.network, dtype) if use_amp else self.network
        self.scaler = (torch.amp.GradScaler("cuda") if use_amp and s.precision == "fp16"
                       else None)
        if meta is not None:
            tensors, _ = checkpoint.read(self.out / LAST)
            restore_last(tensors, self.network, self.ema, self.optimiser, self.device)
            if self.scaler is not None and "scaler_scale" in meta.state:
                self.scaler.update(meta.state["scaler_scale"])

    # ---- checkpoints -------------------------------------------------------------------
    def checkpoint_meta(self, role: str, epochs: int = 0, steps: int = 0,
                        best_epoch: int | None = None,
                        history: list[checkpoint.Evaluation] | None = None
                        ) -> checkpoint.CheckpointMeta:
        """The metadata of a checkpoint of this run (or of a table its loss caches: ``role``
        mu_gt, at step 0)."""
        from bench.provenance import library_versions

        history = [] if history is None else history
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
            state={"scaler_scale": float(self.scaler.get_scale())} if self.scaler else {},
            cost=self._clock.cost() if self._clock is not None and role != "mu_gt" else None)

    def charge(self, cost: checkpoint.TrainingCost | None) -> None:
        """Count ``cost`` (what the run builds on: a distilled student's teacher) in the cost
        its checkpoints record, for a run that starts from step 0 (a resumed one has it in
        the checkpoint it continues from)."""
        if self._clock is not None:
            self._clock.resumed(cost)

    def _best_tensors(self) -> dict[str, torch.Tensor]:
        dtype = torch.float16 if self.settings.weights_dtype == "float16" else torch.float32
        return ema_tensors(self.ema, dtype)

    # ---- the loop ----------------------------------------------------------------------
    def _loss(self, network: nn.Module, rows: torch.Tensor, generator: torch.Generator,
              augment: bool = False) -> losses.LossTerms:
        """The loss on the rows ``rows``; with ``augment`` (training steps under
        ``train.augment``), each row first mapped by a random symmetry."""
        x0, y, y_raw = self.x0[rows], self.y[rows], self.y_raw[rows]
        if augment and self.augmenter is not None:
            x0, y, y_raw = self.augmenter(self.augmenter.draw(len(rows), generator),
                                          x0, y, y_raw)
        state: dict[str, Any] = {}
        if self.state_term is not None:
            term = self.state_term
            state = {"states": lambda x: term(x, y_raw),
                     "state_weight": self.settings.state_loss_weight}
        return self.loss.loss(self, network, Batch(rows, x0, y, y_raw, state), generator)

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
        loop.ema_update(self.ema, self.network, loop.ema_decay_at(step, self.settings.ema_decay))
        return terms

    @torch.no_grad()
    def validate(self) -> tuple[float, list[checkpoint.NoiseBucket]]:
        """The loss of the EMA weights on the validation rows (the same noise every time), and
        L_diff and the predicted x_0's error per noise-level bucket."""
        generator = torch.Generator(self.device).manual_seed(
            seed_of(self.settings.seed, loop.VALIDATION))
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
                                                                     loop.VALIDATION))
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
        """Everything before the first step: data on the device, split, network, and what the
        loss builds (the constraint-aware loss: its V and the mu_GT table)."""
        s = self.settings
        self.loss.prepare(self)
        meta = self._prepare(resume)
        self.schedule = NoiseSchedule(s.schedule, self.device)
        elements = symmetry_group(self.problem) if s.augment else []
        fixed = self.loss.normaliser()
        if meta is not None:
            self.normaliser = meta.normaliser
        elif fixed is not None:
            self.normaliser = fixed
        elif len(elements) > 1:
            self.normaliser = fit_normaliser(self.dataset.x, self.dataset.y, elements)
        else:
            self.normaliser = MinMaxNormaliser.fit(self.dataset.x, self.dataset.y)
        self._tensors(self.normaliser)
        if s.state_loss_weight > 0.0:
            self.state_term = StateTerm.fit(self.problem, self.dataset.x, self.dataset.y,
                                            self.normaliser, self.device)
        self.augmenter = (Augmenter(elements, self.normaliser, self.device)
                          if len(elements) > 1 else None)
        train_rows, val_rows = loop.split(len(self.dataset.x), s.val_fraction, s.seed)
        self.train_rows = torch.as_tensor(train_rows, device=self.device)
        self.val_rows = torch.as_tensor(val_rows, device=self.device)
        self.held_out = (HeldOutSet(self.problem, s.held_out_problems, s.held_out_samples)
                         if s.held_out_problems else None)
        self._build(meta)
        self.loss.setup(self, resume)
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
        self._clock = CostClock(self.device, getattr(self.dataset, "cost", None))
        try:
            return self._train(resume)
        finally:
            self._clock = None

    def _train(self, resume: bool) -> Path:
        s, clock = self.settings, self._clock
        assert clock is not None
        meta = self.setup(resume)
        if meta is not None:
            clock.resumed(meta.cost)
        epoch = meta.epochs_done if meta else 0
        step = meta.steps_done if meta else 0
        best_epoch = meta.best_epoch if meta else None
        history = list(meta.history) if meta else []
        best = min((self._score(e) for e in history if e.epoch == best_epoch), default=None)
        # the kept checkpoint's validation loss, for the progress bar (its score, under
        # select_best_by=last, is minus its step)
        kept = next((e.val_loss for e in history if e.epoch == best_epoch), None)
        per_epoch = -(-len(self.train_rows) // s.batch_size)
        total, epochs = loop.planned_steps(s, per_epoch)
        # 20 evaluations over the run, but none closer than _MIN_STEPS_APART steps: each
        # costs seconds (the held-out check samples DDPM-500), which dwarfed a short run
        every = s.checkpoint_every or max(1, epochs // 20, -(-_MIN_STEPS_APART // per_epoch))
        while step < total:
            generator = torch.Generator(self.device).manual_seed(seed_of(s.seed, loop.EPOCH, epoch))
            order = torch.randperm(len(self.train_rows), generator=generator,
                                   device=self.device)
            sums, count = np.zeros(3), 0
            self.network.train()
            for start in range(0, len(order), s.batch_size):
                if step >= total:
                    break
                rows = self.train_rows[order[start:start + s.batch_size]]
                lr = loop.lr_at(step, total, s)
                began = time.perf_counter()
                terms = self.train_step(rows, generator, step, lr)
                step, count = step + 1, count + 1
                # float() waits for the device: the step's time is its own
                sums += [float(terms.diffusion), float(terms.violation), float(terms.ratio)]
                clock.step(time.perf_counter() - began)
                self.on_progress(TrainProgress("step", epoch + 1, epochs, count, per_epoch,
                                               *(sums / count), best_val_loss=_nan(kept),
                                               step_total=step, steps_total=total))
            epoch += 1
            if epoch % every and step < total:
                continue
            evaluation = self.evaluate(epoch, step, loop.lr_at(step - 1, total, s))
            history.append(evaluation)
            score = self._score(evaluation)
            if best is None or score < best:
                best, best_epoch, kept = score, epoch, evaluation.val_loss
                checkpoint.save(self.out / BEST, self._best_tensors(),
                                self.checkpoint_meta("best", epoch, step, best_epoch, history))
            self._save_last(epoch, step, best_epoch, history)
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
                            self.checkpoint_meta("best", epoch, step, best_epoch, history))
            self._save_last(epoch, step, best_epoch, history)
        charge_best(self.out / BEST, self._last_cost)
        return self.out / BEST

    def _save_last(self, epoch: int, step: int, best_epoch: int | None,
                   history: list[checkpoint.Evaluation]) -> None:
        meta = self.checkpoint_meta("last", epoch, step, best_epoch, history)
        checkpoint.save(self.out / LAST, last_tensors(self.ema, self.network, self.optimiser),
                        meta)
        self._last_cost = meta.cost


def _nan(value: float | None) -> float:
    return math.nan if value is None else value


def train(problem: Problem, dataset: Any, settings: TrainSettings, out: Path, generator: str,
          resume: bool = False, on_progress: Callable[[TrainProgress], None] | None = None,
          command: str = "", loss: TrainingLoss | None = None) -> DiffusionModel:
    """Run :class:`Trainer` with ``loss`` and return the best model (EMA weights), loaded from
    its file."""
    trainer = Trainer(problem, dataset, settings, out, generator, on_progress, command, loss)
    best = trainer.run(resume)
    return DiffusionModel.from_checkpoint(best, trainer.device)
