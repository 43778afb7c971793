"""``constrained``: the constraint-aware diffusion model (Sec. 3.3).

The same network, schedule and sampler as ``ddpm``; only training differs, with the hybrid loss
L = L_diff + lambda * L_vio of eq. (9) (see :mod:`generators.diffusion.losses`): by default V
is scored at the predicted x_0 (beyond the paper; docs/measurements/models.md#predicted-x0),
with ``--preset paper`` or ``violation_on=one_step`` at the paper's one-step sample x~_{k-1}
divided by mu_GT. Its reports say whether a run shows the paper's effect against ``ddpm``, and
add the mu_GT figure (Fig. 2) to every run's plots.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from bench.generator import RefinedSolutions
from bench.problem import Problem
from generators.ddpm import DDPMGenerator
from generators.diffusion.settings import ConstrainedTrainSettings

if TYPE_CHECKING:
    from generators.diffusion.objectives import TrainingLoss


class ConstrainedGenerator(DDPMGenerator):
    """Conditional DDPM trained with the violation-aware hybrid loss."""

    name = "constrained"
    description = ("Constraint-aware diffusion: L_diff + lambda L_vio (Li et al. Sec. 3.3; V at "
                   "the predicted x_0 by default, the paper's x~_{k-1} / mu_GT with "
                   "violation_on=one_step)")
    TrainSettings: ClassVar[type[ConstrainedTrainSettings]] = ConstrainedTrainSettings
    # the authors' runs: their training, V at the one-step sample over mu_GT with 100 draws
    # per estimate, on every row
    train_presets: ClassVar[dict[str, dict[str, Any]]] = {"paper": {
        **DDPMGenerator.train_presets["paper"], "violation_on": "one_step", "mu_gt_draws": 100,
        "violation_rows": None}}

    @classmethod
    def training_loss(cls, settings: Any) -> TrainingLoss:
        """The hybrid loss of eq. (9) under ``settings`` (a ``ConstrainedTrainSettings``)."""
        from generators.diffusion.objectives import HybridLoss

        return HybridLoss(settings)

    @classmethod
    def report_sections(cls, table1: list[dict[str, Any]]) -> list[str]:
        """Whether the run shows the paper's claim: the constraint-aware model beats the
        vanilla one on feasible ratio and on the 25% quantile of V before refinement (nothing
        when the run lacks either). With two or more model seeds of each, the verdict comes
        from the difference's 95% Welch interval across seeds, not from the pooled figures."""
        from bench.stats import difference_ci

        rows = {r["generator"]: r for r in table1}
        ours, vanilla = cls.name, DDPMGenerator.name
        if ours not in rows or vanilla not in rows:
            return []
        c, d = rows[ours], rows[vanilla]
        intervals = {}
        for key in ("feasible_permille", "v_q25", "v_mean"):
            a = list(c.get("by_model", {}).get(key, {}).values())
            b = list(d.get("by_model", {}).get(key, {}).values())
            intervals[key] = difference_ci(a, b)
        # each figure: better, tied, or neither (worse, or an interval that spans 0); a tie
        # is what a V quantile gives once that share of both models' samples is feasible (V
        # 25% quantile 0 for both), and it neither shows nor contradicts the claim
        verdicts = []
        for key, sign in (("feasible_permille", 1.0), ("v_q25", -1.0)):
            if intervals["feasible_permille"] and intervals["v_q25"]:
                diff, low, high = intervals[key]
                better = low > 0.0 if sign > 0 else high < 0.0
                tied = diff == low == high == 0.0
            else:
                diff = c[key] - d[key]
                better, tied = sign * diff > 0.0, diff == 0.0
            verdicts.append("better" if better else "tied" if tied else "neither")
        shown = "neither" not in verdicts and "better" in verdicts
        verdict = "shown" if shown else "NOT shown"
        tie = (" (tied on the quantile: over a quarter of both models' samples are feasible)"
               if verdicts[1] == "tied" else "")
        out = [f"**Paper's effect {verdict} in this run**: {ours} vs {vanilla} feasible "
               f"{c['feasible_permille']:.1f} vs {d['feasible_permille']:.1f} per mille, V 25% "
               f"quantile {c['v_q25']:.2f} vs {d['v_q25']:.2f} (the paper: {ours} better on "
               f"both){tie}."]
        if intervals["feasible_permille"]:
            seeds = (len(c["by_model"]["feasible_permille"]),
                     len(d["by_model"]["feasible_permille"]))
            parts = []
            for key, label, better in (("feasible_permille", "feasible per mille", 1.0),
                                       ("v_q25", "V 25% quantile", -1.0),
                                       ("v_mean", "V mean", -1.0)):
                if intervals[key] is None:
                    continue
                diff, low, high = intervals[key]
                if low * high > 0.0:  # the interval excludes 0
                    word = ours + " better" if better * diff > 0 else ours + " worse"
                else:
                    word = "no difference beyond the seeds' spread"
                parts.append(f"{label} {diff:+.3g} [{low:+.3g}, {high:+.3g}] ({word})")
            out.append(f"{ours} minus {vanilla} across {seeds[0]} vs {seeds[1]} model seeds, "
                       "mean difference [95% Welch interval]: " + "; ".join(parts) + ".")
        return out

    @classmethod
    def figures(cls, problem: Problem, solutions: RefinedSolutions, folder: Path) -> list[Path]:
        """mu_GT over the diffusion step for the run's solutions (Fig. 2)."""
        from generators.diffusion.figures import mu_gt_figure

        return [mu_gt_figure(problem, solutions.x, solutions.y, folder / "mu_gt.png")]
