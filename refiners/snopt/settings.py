"""SNOPT's settings as trajbench exposes them."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from bench.nlp import Transcription
from bench.refiner import RefinerSettings


class SnoptSettings(RefinerSettings):
    """SNOPT's settings as trajbench exposes them; ``options`` passes any other SNOPT option."""

    transcription: Transcription = Field(
        "multiple_shooting",
        description="States lifted into the NLP (sparse; initialised by rolling the "
        "candidate's controls out), or the paper's x only (dense). A problem without a "
        "multiple-shooting form is solved in its own x either way.",
    )
    on_infeasible: Literal["stop", "other_transcription"] = Field(
        "other_transcription",
        description="What a solve that SNOPT ends infeasible (INFO 5-6, 11-16: it minimised "
        "the violation instead) does with the time left: 'stop', or solve again from the same "
        "start in the other transcription (single shooting after multiple shooting, and the "
        "reverse; built on first need, its build counted in the solve's time), whose iterates "
        "take another path; its result is the solve's. From 200 "
        "uniform starts it closes most of SNOPT's shortfall against IPOPT "
        "(docs/measurements/refiners.md#robustness). A problem with one transcription stops.",
    )
    major_optimality_tol: float = Field(
        1e-6, gt=0.0, description="SNOPT 'Major optimality tolerance' (scaled dual infeasibility)."
    )
    major_feasibility_tol: float = Field(
        1e-6, gt=0.0,
        description="SNOPT 'Major feasibility tolerance': nonlinear constraint violation.",
    )
    minor_feasibility_tol: float = Field(
        1e-6, gt=0.0,
        description="SNOPT 'Minor feasibility tolerance': bounds and linearised constraints "
        "in the QP subproblems.",
    )
    minor_iter: int = Field(
        500, ge=1, description="SNOPT 'Minor iterations limit': iterations of one QP subproblem."
    )
    total_minor_iter: int | None = Field(
        None, ge=1,
        description="SNOPT 'Iterations limit': all minor iterations of one solve (reaching it "
        "is max_iter). None: a budget sized from the wall-time limit (twice the fastest "
        "minor-iteration rate this build has seen in a solve of at least 1,000 of them, "
        "5,000 per second before such a solve), reported as time_limit when reached: SNOPT "
        "can loop inside one QP subproblem without calling back, where no wall clock can "
        "stop it.",
    )
    elastic_weight: float = Field(
        100.0, gt=0.0,
        description="SNOPT 'Elastic weight': the weight of the constraint violation when a QP "
        "subproblem is infeasible (SNOPT's default: 1e5; 100 measured best from uniform "
        "starts, docs/measurements/refiners.md#snopt-defaults).",
    )
    hessian: Literal["auto", "full-memory", "limited-memory"] = Field(
        "auto",
        description="SNOPT's quasi-Newton Hessian: full-memory BFGS or limited-memory. "
        "'auto': full memory for single shooting (the dense NLP), SNOPT's own choice otherwise "
        "(limited memory above 75 variables); measured in "
        "docs/measurements/refiners.md#snopt-defaults.",
    )
    block_rows: int = Field(
        64, ge=1,
        description="Constraint rows per pydrake evaluator. pydrake's AutoDiffXd values carry "
        "dense derivatives, so one evaluator over all of w costs rows x variables per call; "
        "blocks of rows over the few variables they touch are much cheaper (two-car, multiple "
        "shooting: about 15 ms per evaluation with one block, 4 ms with blocks of 64 rows).",
    )
    options: dict[str, Any] = Field(
        default_factory=dict,
        description="Further SNOPT options by their SNOPT names, e.g. {'Scale option': 1}.",
    )
