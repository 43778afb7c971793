"""SNOPT's INFO codes and their place in trajbench's status taxonomy."""

from __future__ import annotations

from bench.refiner import Status

# SNOPT's INFO codes -> the fixed taxonomy. From the "EXIT conditions" section (8.6) of
# P. E. Gill, W. Murray, M. A. Saunders, E. Wong, "User's Guide for SNOPT Version 7" (the
# reference pydrake's SnoptSolverDetails.info points to); the texts are SNOPT 7.4-1.2's own,
# as bundled in pydrake. EXIT 0 finished successfully, 10 infeasible, 20 unbounded,
# 30 resource limit, 40 numerical difficulties, 50 user-function errors, 60 undefined
# functions, 70 user termination, 80 storage, 90 input, 140 system error.
INFO_MESSAGES: dict[int, str] = {
    1: "optimality conditions satisfied",
    2: "feasible point found",
    3: "requested accuracy could not be achieved",
    4: "weak QP minimizer",
    5: "elastic objective minimized",
    6: "elastic infeasibilities minimized",
    11: "infeasible linear constraints",
    12: "infeasible linear equality constraints",
    13: "nonlinear infeasibilities minimized",
    14: "linear infeasibilities minimized",
    15: "infeasible linear constraints in QP subproblem",
    16: "infeasible nonelastic constraints",
    21: "unbounded objective",
    22: "constraint violation limit reached",
    31: "iteration limit reached",
    32: "major iteration limit reached",
    33: "the superbasics limit is too small",
    34: "time limit reached",
    41: "current point cannot be improved",
    42: "singular basis",
    43: "cannot satisfy the general constraints",
    44: "ill-conditioned null-space basis",
    45: "unable to compute acceptable LU factors",
    51: "incorrect objective derivatives",
    52: "incorrect constraint derivatives",
    53: "the QP Hessian is indefinite",
    54: "incorrect second derivatives",
    55: "incorrect derivatives",
    56: "irregular or badly scaled problem functions",
    61: "undefined function at the first feasible point",
    62: "undefined function at the initial point",
    63: "unable to proceed into undefined region",
    71: "terminated during function evaluation",
    72: "terminated during constraint evaluation",
    73: "terminated during objective evaluation",
    74: "terminated from monitor routine",
    81: "work arrays must have at least 500 elements",
    82: "not enough character storage",
    83: "not enough integer storage",
    84: "not enough real storage",
    91: "invalid input argument",
    92: "basis file dimensions do not match this problem",
    141: "wrong number of basic variables",
    142: "error in basis package",
}


def status_of(info: int) -> Status:
    """The taxonomy status of a SNOPT INFO code.

    1 is a KKT point to the requested tolerances. 3 ("requested accuracy could not be
    achieved": feasible, optimality only to a reduced accuracy) also counts as converged, as
    IPOPT's Solved_To_Acceptable_Level does in refiners/ipopt.py; the independent check on V
    (and the KKT test) still judges the point. 2 (a feasible point, only asked for with
    "Feasible point") is no optimum and counts as an error. 4 (weak QP minimizer) is
    SQOPT's. 5-6 and 11-16 are SNOPT's infeasibility exits (it minimised the elastic or
    nonlinear infeasibilities instead), 21-22 unbounded iterates, 31-32 the minor/major
    iteration limits, 34 the time limit; everything else (33 superbasics limit, 40s numerical
    difficulties, 50s-60s bad or undefined functions, 70s user termination, ...) is an error.
    """
    if info in (1, 3, 4):
        return "converged"
    if info in (5, 6) or 10 <= info <= 19:
        return "infeasible"
    if 20 <= info <= 29:
        return "diverged"
    if info in (31, 32):
        return "max_iter"
    if info == 34:
        return "time_limit"
    return "error"


def message_of(info: int) -> str:
    return f"SNOPT INFO {info}: {INFO_MESSAGES.get(info, 'unknown exit code')}"
