"""Sequential quadratic programming (SQP) with OSQP subproblems set up once per problem.

At an iterate w with multipliers lam the step d solves the QP subproblem

    min_d 1/2 d'(H + mu I)d + grad f(w)'d   s.t.   l <= A d <= u,
    A = [Jh; Jg; E],   l = [-h; -inf; lo - w_E],   u = [-h; -g; hi - w_E],

E selecting the variables with a finite box bound. H is the exact Lagrangian Hessian made
positive definite: far from a KKT point by a Gershgorin diagonal shift (robust), near one as
H + rho A_W'A_W + delta I (A_W the equality and predicted-active rows, which leaves the QP's
solution unchanged, delta from the LDL' inertia as in IPOPT), so the local rate is Newton's;
or a damped block-BFGS approximation. mu is a proximal term, x10 after short steps and /10
after full ones. A and H keep CasADi's structural sparsity (explicit zeros included), so OSQP
is set up once per problem in :meth:`SqpRefiner.build` and each QP only updates values in
place, warm-started from the previous step and multipliers, with OSQP's rho restored (a rho
adapted to the previous QP made the next one ~10x slower). ADMM runs at a loose tolerance and
polishes; the polished solution is taken when its own QP KKT residual is below a fraction of
the NLP's (the active set was found), else ADMM continues at eps / 10 and polishes again.
Steps are globalised by Armijo backtracking on the l1 merit
phi(w) = f + nu_h |h|_1 + nu_g |max(0, g)|_1 (Powell's penalty rule). A QP
whose linearised constraints are inconsistent is replaced by its elastic version
(g + Jg d <= v, v >= 0, cost + nu_e sum v), and where that is inconsistent too (equalities out
of reach of the bounds), by one with every constraint relaxed (h + Jh d = p - q as well), as
SNOPT's elastic mode relaxes them.

The package in one job per module: :mod:`.settings` (the settings), :mod:`.model` (the
compiled NLP and the QP's fixed sparsity), :mod:`.hessian` (convexification, inertia
correction, block BFGS), :mod:`.qp` (the QP and its OSQP and cvxpy backends), :mod:`.iteration`
(the merit function, the KKT test and the line search) and :mod:`.refiner` (the SQP loop).
"""

from refiners.sqp.iteration import evaluate
from refiners.sqp.qp import CvxpyQp, OsqpQp
from refiners.sqp.refiner import SqpRefiner
from refiners.sqp.settings import SqpSettings

__all__ = ["CvxpyQp", "OsqpQp", "SqpRefiner", "SqpSettings", "evaluate"]
