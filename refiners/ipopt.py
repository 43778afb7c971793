"""IPOPT through CasADi's ``nlpsol``: one parametric solver per problem (y is CasADi's ``p``).

Two transcriptions of the same NLP: ``multiple_shooting`` lifts the states into the decision
vector (sparse Jacobian and Hessian; initialised by rolling the candidate's controls out) and
``single_shooting`` solves over the paper's x directly (dense). The result is always the
problem's own x.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from bench.errors import ConfigError
from bench.nlp import SymbolicNLP, Transcription
from bench.problem import Problem
from bench.refiner import Refiner, RefinerSettings, SolverOutcome, Status

# IPOPT's return_status (CasADi's stats()["return_status"]) -> the fixed taxonomy.
STATUS_MAP: dict[str, Status] = {
    "Solve_Succeeded": "converged",
    "Solved_To_Acceptable_Level": "converged",
    "Infeasible_Problem_Detected": "infeasible",
    "Restoration_Failed": "infeasible",
    "Maximum_Iterations_Exceeded": "max_iter",
    "Maximum_WallTime_Exceeded": "time_limit",
    "Maximum_CpuTime_Exceeded": "time_limit",
    "Diverging_Iterates": "diverged",
    "Search_Direction_Becomes_Too_Small": "diverged",
}

# Options that let a good start stay good when no duals come with it: a small initial barrier
# parameter, so the first iterates are not pulled towards the analytic centre, and a small push
# off the bounds. Measured on 2 cores (benchmarks/refiner_speed.py has the comparison): from
# solutions perturbed by N(0, 0.05) on the controls, tabletop 16 ms / 14 iterations against
# 23 ms / 19 with IPOPT's defaults; from the exact solution 9 ms / 6 against 24 ms / 18. Uniform
# starts are not hurt (tabletop 11/20 vs 12/20 converged, two-car 20/20 both), so it is the default.
WARM_PROFILE: dict[str, Any] = {
    "mu_init": 1e-4,
    "bound_push": 1e-6,
    "bound_frac": 1e-6,
    "mu_strategy": "monotone",
}


class IpoptSettings(RefinerSettings):
    """IPOPT's settings as trajbench exposes them; ``options`` passes any other IPOPT option."""

    transcription: Transcription = Field(
        "multiple_shooting", description="States lifted into the NLP, or the paper's x only."
    )
    hessian: Literal["exact", "limited-memory"] = Field(
        "exact", description="Exact Lagrangian Hessian or L-BFGS (hessian_approximation)."
    )
    start_profile: Literal["default", "warm"] = Field(
        "warm",
        description="'warm': options that exploit a good primal start without duals "
        "(small mu_init, small bound push); 'default': IPOPT's own.",
    )
    tol: float = Field(
        1e-8, gt=0.0, description="IPOPT's overall (scaled KKT) tolerance; tight enough that a "
        "restart at a solution stays within 1e-6 (relative) of its objective.")
    constr_viol_tol: float = Field(1e-6, gt=0.0, description="Absolute constraint violation.")
    linear_solver: str = Field("mumps", description="IPOPT's sparse linear solver.")
    backoff: float = Field(
        0.0, ge=0.0, le=1e3, description="Solve with every inequality tightened to g(x) <= "
        "-backoff (in the constraint's own units): a solution keeps that slack, where an "
        "optimum otherwise sits on its active constraints. Success is still judged on the "
        "problem's own constraints. For training data: "
        "docs/measurements/models.md#backed-off-data.")
    options: dict[str, Any] = Field(
        default_factory=dict, description="Further IPOPT options, e.g. {'mu_init': 1e-2}."
    )

    @field_validator("options")
    @classmethod
    def _plain_values(cls, options: dict[str, Any]) -> dict[str, Any]:
        # IPOPT takes strings, integers and finite reals; whether it knows a name is asked of
        # IPOPT itself when the solver is built (IpoptRefiner.build)
        for key, value in options.items():
            if isinstance(value, bool) or not isinstance(value, (str, int, float)):
                raise ValueError(f"IPOPT option {key!r} must be a string or a number, "
                                 f"got {value!r}")
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"IPOPT option {key!r} must be finite, got {value!r}")
        return options


@dataclass
class _Built:
    solver: Any
    nlp: SymbolicNLP
    lbg: np.ndarray
    ubg: np.ndarray


class IpoptRefiner(Refiner):
    """IPOPT (interior point) via CasADi, exact Hessian, multiple shooting by default."""

    name = "ipopt"
    description = "IPOPT through CasADi nlpsol; multiple or single shooting, exact or L-BFGS"
    default = True  # bench solve / data / run use IPOPT unless told otherwise
    margin_setting = "backoff"  # what bench data --backoff sets
    Settings = IpoptSettings
    settings: IpoptSettings

    def ipopt_options(self) -> dict[str, Any]:
        s = self.settings
        options: dict[str, Any] = {
            "print_level": 0,
            "sb": "yes",
            "tol": s.tol,
            "constr_viol_tol": s.constr_viol_tol,
            "max_iter": s.max_iter,
            "max_wall_time": s.time_limit_s,
            "linear_solver": s.linear_solver,
            "hessian_approximation": s.hessian,
        }
        if s.start_profile == "warm":
            options.update(WARM_PROFILE)
        options.update(s.options)
        return options

    def build(self, problem: Problem) -> _Built:
        import casadi as ca

        nlp = problem.nlp(self.settings.transcription)
        n_ineq, n_eq = nlp.ineq.shape[0], nlp.eq.shape[0]
        solver = _nlpsol(f"ipopt_{problem.name}",
                         {"x": nlp.w, "p": nlp.y, "f": nlp.objective,
                          "g": ca.vertcat(nlp.ineq, nlp.eq)}, self.ipopt_options())
        lbg = np.concatenate([np.full(n_ineq, -np.inf), np.zeros(n_eq)])
        ubg = np.concatenate([np.full(n_ineq, -self.settings.backoff), np.zeros(n_eq)])
        return _Built(solver=solver, nlp=nlp, lbg=lbg, ubg=ubg)

    def check_solver(self, problem: Problem, built: _Built) -> str | None:
        """IPOPT takes some options at build time and refuses others only when it solves (a
        linear solver this build cannot load, e.g. linear_solver=ma57 without HSL, is
        return status Invalid_Option on every solve). One solve of a two-variable NLP with
        the same options finds those in milliseconds."""
        import casadi as ca

        w, p = ca.SX.sym("w", 2), ca.SX.sym("p")
        probe = _nlpsol("ipopt_probe", {"x": w, "p": p, "f": (w[0] - p) ** 2 + w[1] ** 2,
                                        "g": w[0] + w[1]}, self.ipopt_options())
        with _captured_output() as output:
            probe(x0=[1.0, 1.0], p=0.5, lbg=-np.inf, ubg=0.0)
        status = str(probe.stats().get("return_status", ""))
        if status == "Invalid_Option":
            said = _ipopt_says(output())
            return ("IPOPT refuses its options (return status Invalid_Option"
                    + (f": {said}" if said else "; is the linear solver "
                       f"'{self.settings.linear_solver}' available in this IPOPT build?")
                    + ")")
        return None

    def solve(self, problem: Problem, built: _Built, y: np.ndarray,
              x0: np.ndarray) -> SolverOutcome:
        nlp = built.nlp
        w0 = nlp.lift(x0, y)
        start = time.perf_counter()
        try:
            solution = built.solver(x0=w0, p=y, lbx=nlp.lower, ubx=nlp.upper,
                                    lbg=built.lbg, ubg=built.ubg)
        except RuntimeError as err:  # CasADi raises on evaluation errors it cannot recover
            return SolverOutcome(x=x0, status="error", message=str(err).splitlines()[0],
                                 iterations=0, solve_time_s=time.perf_counter() - start)
        elapsed = time.perf_counter() - start
        stats = built.solver.stats()
        message = str(stats.get("return_status", "unknown"))
        w = np.asarray(solution["x"]).reshape(-1)
        x = nlp.project(w)
        status = STATUS_MAP.get(message, "error")
        if status == "converged" and not np.all(np.isfinite(x)):
            status = "error"
        return SolverOutcome(x=x, status=status, message=message,
                             iterations=int(stats.get("iter_count", 0)),
                             solve_time_s=_solver_time(stats, elapsed))


def _nlpsol(name: str, nlp: dict[str, Any], ipopt_options: dict[str, Any]) -> Any:
    """``casadi.nlpsol`` for IPOPT; options IPOPT refuses are one ConfigError (IPOPT prints
    the option's documentation on stdout, which is captured for the one line)."""
    import casadi as ca

    with _captured_output() as output:
        try:
            return ca.nlpsol(name, "ipopt", nlp, {"ipopt": ipopt_options, "print_time": False,
                                                  "error_on_fail": False})
        except RuntimeError as err:
            text = str(err)
            if "IPOPT option" not in text and "Invalid options" not in text and (
                    "type mismatch" not in text):
                raise
            said = _ipopt_says(output()) or text.strip().splitlines()[-1].split(": ", 1)[-1]
            if said == "type mismatch":
                said = "an option's value has the wrong type (type mismatch)"
            raise ConfigError(f"IPOPT refuses its options: {said}") from None


def _ipopt_says(text: str) -> str:
    """IPOPT's own account of a refused option: its first line that names one."""
    for line in text.splitlines():
        line = line.strip()
        if line.startswith(("Setting:", "Exception", "Tried to obtain", "No such")):
            return line.removesuffix(" Check the option documentation.")
    return ""


@contextlib.contextmanager
def _captured_output() -> Iterator[Any]:
    """What the C++ solver writes on file descriptor 1 inside the block, kept from the
    terminal; yields a function that returns what was written so far."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (replaced by a caller)
        yield lambda: ""
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    kept: list[str] = []  # what was written, once the block is left
    with tempfile.TemporaryFile() as sink:

        def written() -> str:
            if kept:
                return kept[0]
            _flush_c_stdio()
            sink.seek(0)
            return sink.read().decode(errors="replace")

        os.dup2(sink.fileno(), fd)
        try:
            yield written
        finally:
            kept.append(written())
            os.dup2(saved, fd)
            os.close(saved)


def _flush_c_stdio() -> None:
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL(None).fflush(None)


def _solver_time(stats: dict[str, Any], elapsed: float) -> float:
    """Wall time of the solve itself: CasADi's own total when it reports one."""
    total = stats.get("t_wall_total")
    return float(total) if total is not None and math.isfinite(total) else elapsed
