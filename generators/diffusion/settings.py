"""Settings of a diffusion run: network, noise schedule, training, hybrid loss and sampling.

The defaults are a recipe that learns on a CPU, chosen by measurement
(docs/measurements/models.md#recipe): x_0 prediction, training on the problem's symmetries, a
budget of 12,000 steps at batch 256, Adam at 1e-3 with a 200-step warm-up and cosine decay, a
small MLP U-Net (widths 256/256, 1.49M parameters for n = 161; a 3 MB checkpoint with float16
weights, so trained models ship with the package), and sampling with the paper's 500 ancestral
DDPM steps without classifier-free guidance (w = 0). The authors' runs (REFERENCE-FACTS.md)
differ: epsilon prediction, lr 8e-5 constant, batch 512, 200 epochs, their 1-D U-Net
(:func:`paper_network`), DDPM-500 with w = 4; ``bench train --preset paper`` trains that way,
and ``guidance_weight=4`` samples that way.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from bench.generator import GeneratorSettings
from bench.settings import OPTION

Device = Literal["auto", "cpu", "cuda"]
PredictionType = Literal["epsilon", "sample", "v_prediction"]


class _Frozen(BaseModel):
    # Non-finite numbers are refused at once: an lr of inf trains to NaN, a width of 1e9 fails
    # deep inside torch; every size has a ceiling far above any sensible run.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class NetworkSettings(_Frozen):
    """The noise predictor eps_theta(x_k, k, y); ``kind`` picks one, the sizes shape it.

    The authors' net is ``kind="unet1d"`` with the defaults below (channels 512/512/1024). The
    MLP U-Net with ``mlp_dims=(512, 512, 1024)`` is the same widths without convolutions.
    """

    kind: Literal["mlp", "unet1d"] = Field(
        "mlp", description="mlp: residual MLP U-Net over x as a vector; unet1d: the authors' "
        "1-D convolutional U-Net over x as a 1-channel sequence.")
    mlp_dims: tuple[int, ...] = Field(
        (256, 256), min_length=1,
        description="Widths of the MLP U-Net's down path (the up path mirrors it). Keep the "
        "first at least n: a narrower input layer is a bottleneck the model cannot fit past.")
    unet_dim: int = Field(128, ge=8, le=4096, description="Base channels of the 1-D U-Net.")
    unet_mults: tuple[int, ...] = Field(
        (4, 4, 8), min_length=1, description="Channel multipliers per 1-D U-Net level.")
    groups: int = Field(8, ge=1, le=1024, description="GroupNorm groups in every ResNet block.")
    time_dim: int = Field(64, ge=2, le=8192, description="Size of the sinusoidal embedding of k "
                          "(authors: 128).")
    time_emb_dim: int = Field(
        64, ge=1, le=16384, description="Time embedding after its two-layer MLP (authors: 512).")
    cond_hidden: int = Field(
        128, ge=1, le=16384, description="Hidden layer of the condition encoder (authors: 256).")
    cond_emb_dim: int = Field(64, ge=1, le=16384, description="Condition embedding (authors: 512).")
    condition_at_input: bool = Field(
        False, description="MLP U-Net only: y also enters the first layer beside x_k, so the "
        "whole network reads it (otherwise only through every block's FiLM of its embedding).")

    @model_validator(mode="after")
    def _divisible_by_groups(self) -> NetworkSettings:
        widths = (self.mlp_dims if self.kind == "mlp"
                  else (self.unet_dim, *(self.unet_dim * m for m in self.unet_mults)))
        bad = [w for w in widths if w % self.groups]
        if bad:
            raise ValueError(f"widths {bad} are not divisible by groups={self.groups}")
        if self.time_dim % 2:
            raise ValueError(f"time_dim must be even, got {self.time_dim}")
        if any(not 1 <= w <= 16384 for w in self.mlp_dims):
            raise ValueError(f"mlp_dims must be between 1 and 16384, got {list(self.mlp_dims)}")
        if self.condition_at_input and self.kind != "mlp":
            raise ValueError("condition_at_input is for kind=mlp only")
        if any(not 1 <= m <= 64 for m in self.unet_mults):
            raise ValueError(f"unet_mults must be between 1 and 64, got {list(self.unet_mults)}")
        return self


def paper_network() -> NetworkSettings:
    """The authors' network (REFERENCE-FACTS.md), without its attention layers."""
    return NetworkSettings(kind="unet1d", unet_dim=128, unet_mults=(4, 4, 8), time_dim=128,
                           time_emb_dim=512, cond_hidden=256, cond_emb_dim=512)


class ScheduleSettings(_Frozen):
    """The forward process q(x_k | x_0) and the reverse-step variance (Sec. 3.2)."""

    num_train_timesteps: int = Field(
        500, ge=2, le=100_000, description="K, the number of diffusion steps.")
    beta_schedule: Literal["squaredcos_cap_v2", "linear", "scaled_linear", "sigmoid"] = Field(
        "squaredcos_cap_v2", description="diffusers' name; squaredcos_cap_v2 is the cosine "
        "schedule (s = 0.008, betas clipped at 0.999) the authors ran.")
    variance_type: Literal["fixed_small", "fixed_large"] = Field(
        "fixed_small", description="sigma_k^2 of the reverse step: the posterior variance "
        "(what the authors' code samples with) or beta_k (what the paper writes).")
    clip_sample: bool = Field(True, description="Clamp the predicted x_0 to [-1, 1] at every "
                              "sampling step (authors).")
    prediction_type: PredictionType = Field(
        "sample", description="What the network predicts from (x_k, k, y): the clean sample "
        "x_0 ('sample', the default: an epsilon model ignored y where the goal is decided, "
        "docs/measurements/models.md#recipe), the noise eps (the paper, eq. 4) or "
        "v = sqrt(alphabar) eps - "
        "sqrt(1 - alphabar) x_0 (Salimans and Ho 2022). Recorded in every checkpoint; "
        "checkpoints made before the setting existed are epsilon models.")


#: Training settings added with one default and later given another: a run whose recorded
#: settings lack the key ran with the value here, not with today's default.
ABSENT_MEANS: dict[str, Any] = {"augment": False}

_Beta = Annotated[float, Field(ge=0.0, lt=1.0)]  # Adam's decay rates of its moment estimates


class TrainSettings(_Frozen):
    """One training run of the vanilla model: L_diff of eq. (4) with condition dropout."""

    @staticmethod
    def as_recorded(training: dict[str, Any]) -> dict[str, Any]:
        """A checkpoint's recorded settings with the settings it predates filled in as it ran
        (:data:`ABSENT_MEANS`), ready to validate with this version's defaults for the rest."""
        return {**ABSENT_MEANS, **training}

    network: NetworkSettings = NetworkSettings()
    schedule: ScheduleSettings = ScheduleSettings()
    p_uncond: float = Field(0.1, ge=0.0, lt=1.0, description="Probability that a training "
                            "condition is replaced by the null condition (zeros).")
    epochs: int = Field(
        200, ge=1, le=1_000_000, description="Passes over the training rows (ignored when `steps` "
        "is set).")
    steps: int | None = Field(
        12000, ge=1, le=100_000_000,
        description="Train for exactly this many optimiser steps (setting `epochs` alone "
        "means epochs instead) rather than "
        "`epochs` epochs (the last epoch may be partial); a budget that does not change with "
        "the dataset's size.")
    batch_size: int = Field(256, ge=1, le=1_000_000, description="Rows per step (authors: "
                            "512).")
    lr: float = Field(1e-3, gt=0.0, le=1.0, description="Adam learning rate (the peak, with "
                      "a schedule; authors: 8e-5), in (0, 1]: Adam moves each weight by about "
                      "lr per step.")
    lr_schedule: Literal["constant", "cosine"] = Field(
        "cosine", description="Cosine decay from `lr` to 0 over the run's steps after the "
        "warm-up, or constant (authors).")
    warmup_steps: int = Field(
        200, ge=0, le=100_000_000, description="Linear learning-rate warm-up from 0 over this many "
        "steps.")
    betas: tuple[_Beta, _Beta] = Field(
        (0.9, 0.99), description="Adam betas (beta_1, beta_2), each in [0, 1).")
    ema_decay: float = Field(0.995, ge=0.0, lt=1.0, description="EMA of the weights; the EMA "
                             "weights are the ones saved for sampling.")
    grad_clip: float = Field(1.0, gt=0.0, description="Gradient norm clipping.")
    augment: bool = Field(
        True, description="Train on the problem's symmetry group (`bench describe` lists "
        "it): every step maps each training row by a random element g, x -> g(x) and "
        "y -> g(y), and the normalisation spans the rows' images. A problem without "
        "symmetries trains as without. A run recorded before the setting existed trained "
        "without (docs/measurements/models.md#recipe).")
    solutions: Literal["all", "best"] = Field(
        "all", description="Which of a problem's kept solutions train the model: all (the "
        "paper's: every local optimum its uniform starts reached) or best (the one of lowest "
        "objective per problem: one optimum each, from fewer rows). "
        "docs/measurements/optimal-starts.md#best-solutions.")
    state_loss_weight: float = Field(
        0.0, ge=0.0, le=1e6,
        description="Beyond the paper: add this weight times the mean squared difference of "
        "the states that the predicted x_0 and x_0 roll out to (each state component divided "
        "by its spread over the training rollouts), so that control errors which add up along "
        "the path are weighed where the constraints read them; 0 is off (the paper). "
        "docs/measurements/models.md#recipe.")
    val_fraction: float = Field(0.1, gt=0.0, lt=1.0, description="Rows held out for "
                                "validation (the loss by noise level; select_best_by).")
    seed: int = Field(0, ge=0, description="Seeds the split, the network's initial weights, the "
                      "batch order and the noise.")
    checkpoint_every: int | None = Field(
        None, ge=1, description="Evaluate and checkpoint every this many epochs (and after "
        "the last step); None: 20 times over the run, evenly spaced, and at most once per 100 "
        "optimiser steps (a 50-step run on a small dataset spent most of its 2 minutes in 20 "
        "held-out checks).")
    weights_dtype: Literal["float32", "float16"] = Field(
        "float16", description="How the best checkpoint stores the EMA weights; float16 "
        "halves the file (for shipping); sampling always computes in float32.")
    device: Device = "auto"
    precision: Literal["fp32", "bf16", "fp16"] = Field(
        "fp32", description="Autocast of the network on CUDA; ignored on CPU (always fp32).")
    noise_buckets: int = Field(
        5, ge=1, le=100, description="Validation reports its loss and the error of the "
        "predicted x_0 in this many equal ranges of k (low k = little noise).")
    held_out_problems: int = Field(
        16, ge=0, le=10_000,
        description="At every checkpoint, sample this many fixed problems of a "
        "validation stream (disjoint from training and test problems) and record V mean, "
        "V by constraint group and the feasible ratio; 0 skips it.")
    held_out_samples: int = Field(4, ge=1, le=1000, description="Candidates per held-out problem.")
    held_out_sampler: Literal["ddpm", "ddim", "dpm"] = Field(
        "ddpm", description="The sampler of the held-out check (the other sampling settings at "
        "their defaults): the default sampler, so the check sees what `bench sample` draws. "
        "Under DDIM-50 (the check before) the quadrotor's constrained model had 0 per mille "
        "feasible and its goal held in 0% of samples, while DDPM-500 drew 81% feasible.")
    held_out_steps: int | None = Field(
        None, ge=1, le=10_000,
        description="Reverse steps of the held-out check; None: all K (DDPM-500 of 16 x 4 "
        "quadrotor samples: 6 s on the busy 2-core development machine).")
    select_best_by: Literal["last", "val_loss", "held_out_violation"] = Field(
        "last", description="Which checkpoint is kept as best: the last (the end of the "
        "learning-rate decay), the lowest validation loss (the authors') or the lowest mean V "
        "of the held-out samples. May change on resume; a finished run resumed with 'last' "
        "keeps its last checkpoint. docs/measurements/models.md#keep-last-checkpoint: on "
        "tabletop the validation loss is "
        "flat after a third of the run while the samples keep improving.")

    @model_validator(mode="before")
    @classmethod
    def _epochs_without_steps(cls, data: Any) -> Any:
        """Asking for ``epochs`` alone means epochs, not the default step budget."""
        if isinstance(data, dict) and "epochs" in data and "steps" not in data:
            data = {**data, "steps": None}
        return data

    @model_validator(mode="after")
    def _selection_needs_held_out(self) -> TrainSettings:
        if self.select_best_by == "held_out_violation" and self.held_out_problems == 0:
            raise ValueError("select_best_by=held_out_violation needs held_out_problems > 0")
        return self


class ConstrainedTrainSettings(TrainSettings):
    """A run of the constraint-aware model: L = L_diff + lambda * L_vio (eq. 9), V at the
    predicted x_0 (default) or at x~_{k-1} over mu_GT (the paper; ``violation_on``)."""

    lambda_vio: float = Field(0.1, ge=0.0, le=1e6, description="lambda of eq. (9), in [0, "
                              "1e6] (authors: 0.1 with K_max = 500, or 1 with K_max = 100).")
    k_max: int = Field(500, ge=1, le=100_000, description="L_vio counts only steps k <= K_max.")
    violation_on: Literal["one_step", "predicted_x0"] = Field(
        "predicted_x0", description="Where L_vio scores V: beyond the paper (the default), at "
        "the predicted x_0 itself, unnormalised (its reference V(x_0) is about 0), so that the "
        "prediction at high noise, where a path's way round the obstacles is decided, is "
        "pushed out of them too; or at the one-step sample x~_{k-1} divided by mu_GT (the "
        "paper, `--preset paper`). A run recorded before the setting existed scored the "
        "one-step sample. docs/measurements/models.md#predicted-x0.")

    violation_weights: dict[str, Annotated[float, Field(ge=0.0, allow_inf_nan=False)]] = Field(
        default_factory=dict, description="A weight per constraint family (as `bench "
        "describe` lists them) on its terms of V in L_vio (and in mu_GT, V's reference there), "
        "e.g. violation_weights.goal=10; a family not named weighs 1 (the paper: every term "
        "1). The V that held-out checks and tables report stays unweighted. "
        "docs/measurements/models.md#heavier-goal-term.")

    @staticmethod
    def as_recorded(training: dict[str, Any]) -> dict[str, Any]:
        """As :meth:`TrainSettings.as_recorded`; a run from before ``violation_on`` scored
        the one-step sample (the paper's L_vio)."""
        return {**ABSENT_MEANS, "violation_on": "one_step", **training}
    mu_gt_draws: int = Field(
        32, ge=1, le=10_000,
        description="N, draws of q(x_{k-1} | x_0) per mu_GT estimate (eq. 8). The "
        "authors drew 100 at every step; here each row is estimated once per grid k, and 32 "
        "keeps that one-time table at a fraction of the run on a CPU.")
    mu_gt_grid: int = Field(
        16, ge=2, le=10_000, description="mu_GT is precomputed for every training row at this "
        "many k in [1, K_max] (denser at small k) and interpolated linearly in k.")
    mu_gt_floor: float = Field(
        1.0, gt=0.0, description="mu_GT is floored here, in V's units, before dividing (the "
        "authors have none; at k = 1 mu_GT is V(x_0), about 0). With a floor at the "
        "feasibility tolerance (1e-3) the few rows with k near 1 had V / mu_GT in the hundreds "
        "and dominated the clipped gradient: the shipped two-car model's held-out V 25% "
        "quantile was 127.5 with it and 12.7 with 1.0 (docs/measurements/models.md#paper-silent).")
    violation_rows: int | None = Field(
        128, ge=1, le=1_000_000,
        description="Score V on at most this many (random) rows of a batch, "
        "reweighted so the term stays an unbiased estimate of the authors' batch mean; None "
        "scores every eligible row (the authors). Default 128; batches of 128 or fewer rows "
        "score every row. At batch 512 a hybrid step cost 1.11x (tabletop) and 1.46x "
        "(two-car) a vanilla one, 0.92x and 1.05x with native_violation "
        "(benchmarks/diffusion.py).")
    compile_violation: bool = Field(
        False, description="Compile the batched V that the hybrid loss and the mu_GT table "
        "use with torch.compile (dynamic shapes): on the 2-core development machine two-car "
        "V forward+backward at 128 rows took 7 ms instead of 34 ms, after a one-time compile "
        "of about 6 min with a cold cache (kept in torch's inductor cache for later runs). "
        "Worth it for long runs; off by default so short runs and tests start at once.")
    native_violation: bool = Field(
        False, description="Take the V of the hybrid loss and the mu_GT table from the "
        "native kernel (generators.native: the problem's CasADi V and exact gradient as one "
        "vectorised C loop over the rows, float64; built once by the system's C compiler in "
        "seconds and cached on disk) instead of torch's autograd through the rollout.")

    @model_validator(mode="after")
    def _k_max_in_range(self) -> ConstrainedTrainSettings:
        if self.k_max > self.schedule.num_train_timesteps:
            raise ValueError(f"k_max ({self.k_max}) exceeds the number of diffusion steps "
                             f"({self.schedule.num_train_timesteps})")
        if self.compile_violation and self.native_violation:
            raise ValueError("compile_violation and native_violation both choose who computes "
                             "V; set one")
        return self


class DistillTrainSettings(TrainSettings):
    """One distillation run (:mod:`generators.diffusion.distillation`): the student of
    ``teacher`` (its network, schedule and normalisation), trained on the teacher's samples
    of the dataset's conditions."""

    teacher: str | None = Field(
        None, description="The teacher: a diffusion checkpoint of this problem (ddpm or "
        "constrained; a .safetensors file or a training directory). Required.")
    teacher_sampler: Literal["ddim", "dpm"] = Field(
        "dpm", description="The teacher's deterministic sampler whose map from noise to "
        "sample the student learns (DDIM with eta 0, or DPM-Solver++).")
    teacher_steps: int = Field(5, ge=1, le=10_000, description="The teacher sampler's steps "
                               "(default: the screened pool's recipe, DPM-Solver++ with 5).")
    teacher_guidance_weight: float = Field(
        0.0, ge=-100.0, le=100.0, description="The teacher's classifier-free guidance w "
        "(0: its conditional model, as the screened pool samples it).")
    steps: int | None = Field(4000, ge=1, le=100_000_000, description="Optimiser steps.")
    lr: float = Field(3e-4, gt=0.0, le=1.0, description="Adam's peak learning rate (the "
                      "student starts from the teacher's weights).")
    augment: bool = Field(False, description="Must stay off: the teacher's samples belong to "
                          "each row's own y.")
    held_out_sampler: Literal["ddpm", "ddim", "dpm"] = Field(
        "ddim", description="The held-out check samples as the student is sampled: DDIM, "
        "one step.")
    held_out_steps: int | None = Field(1, ge=1, le=10_000, description="One step.")

    @model_validator(mode="after")
    def _one_step_student(self) -> DistillTrainSettings:
        if self.augment:
            raise ValueError("augment must be false: the teacher's samples belong to each "
                             "row's own y")
        if self.schedule.prediction_type != "sample":
            raise ValueError("the student predicts x_0 (schedule.prediction_type sample)")
        return self


class DiffusionSettings(GeneratorSettings):
    """How a trained diffusion generator samples, and from which checkpoint."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    checkpoint: str | None = Field(
        None, json_schema_extra=OPTION, description="A .safetensors checkpoint (or a training "
        "directory: its best checkpoint); None uses the one shipped for the problem, if any.")
    prediction_type: PredictionType | None = Field(
        None, description="None: what the checkpoint records. Set, it states what the "
        "checkpoint must be; a checkpoint of another prediction type is refused.")
    sampler: Literal["ddpm", "ddim", "dpm"] = Field(
        "ddpm", json_schema_extra=OPTION, description="Reverse process: ancestral DDPM "
        "(default, the paper's; the hybrid loss trains its one-step posterior sample, and "
        "the constraint-aware model's feasible ratio drops to 0 under DDIM-50, "
        "docs/measurements/models.md#sampler-trained-for), DDIM (with `steps` 50 a "
        "tenth of the cost, as good for the vanilla model), or DPM-Solver++ (2M), all on the "
        "model's own noise schedule.")
    steps: int | None = Field(None, ge=1, le=100_000, json_schema_extra=OPTION,
                              description="Reverse steps; None = K (the paper: 500).")
    guidance_weight: float = Field(
        0.0, ge=-100.0, le=100.0, json_schema_extra=OPTION,
        description="w in the paper's (w + 1) eps(y) - w eps(null); w = 0 is the "
        "conditional model. The authors' scale 5 (null + 5 (cond - null)) is w = 4.")
    guidance_rescale: float = Field(0.7, ge=0.0, le=1.0, description="phi of guidance "
                                    "rescale (Lin et al. 2023); authors 0.7.")
    # sigma_k = eta * (the posterior's standard deviation); past 1 the direction term
    # sqrt(1 - alphabar_prev - sigma_k^2) takes a negative root: eta 1.5 gave every tabletop
    # candidate NaN (exit 0), 1.0 none
    eta: float = Field(0.0, ge=0.0, le=1.0, description="DDIM's eta in [0, 1] (0: "
                       "deterministic, 1: DDPM's posterior variance).")
    timestep_spacing: Literal["trailing", "leading", "linspace"] = Field(
        "trailing", description="Which of the K steps a shorter sampler visits; trailing "
        "starts at k = K (identical to the full chain when steps = K).")
    batch_size: int = Field(
        1024, ge=1, le=1_000_000, description="Candidates per network call (guidance evaluates 2x "
        "this many rows in one forward pass).")
    device: Device = Field("auto", json_schema_extra=OPTION,
                           description="Where the network runs: auto (a GPU if there is one), "
                           "cpu or cuda.")
    threads: int | None = Field(
        None, ge=1, le=1024, description="torch CPU threads while sampling. None: one thread "
        "for up to 256 rows (bench run samples K candidates of one problem at a time, where "
        "more threads only synchronise: 10 candidates took 0.09 s on one thread and 1.7-10 s "
        "on two on a busy 2-core machine), torch's own setting for bigger batches.")
