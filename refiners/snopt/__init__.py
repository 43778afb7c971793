"""SNOPT (sparse SQP, the solver of Li et al.) through pydrake's MathematicalProgram.

An optional extra: ``pip install -e '.[snopt]'`` installs the ``drake`` package, whose pydrake
bundles SNOPT. pydrake is imported only inside functions, so this module imports without it
(``skip()`` then says why the refiner cannot run, and ``build`` raises).

The cost and the constraints come from the problem's CasADi expressions (the lifted NLP of
multiple shooting, or the paper's x), compiled once per problem with y as a parameter, with
exact first derivatives. The constraint vector (g; h) goes to SNOPT as a few
:class:`pydrake.solvers.PyFunctionConstraint` blocks of rows, each a CasADi function of the
variables those rows touch returning the values and the Jacobian's non-zeros, declared with
that sparsity pattern, and answered to pydrake as AutoDiffXd values (value from CasADi,
derivatives = Jacobian times the input's derivatives). Blocks, because pydrake's AutoDiffXd
values carry dense derivative vectors: one evaluator over all of w costs rows x variables per
call whatever the sparsity. A cost with a constant gradient (minimum time: J = t) goes in as
a linear cost, so SNOPT sees a linear objective row and no Python call is made for it. The
MathematicalProgram is built once; y lives in a mutable holder the evaluators read, and each
solve passes its own initial guess.

The wall-time limit ``time_limit_s`` is enforced three ways, because none suffices alone
(checked with pydrake 1.51.1, which bundles SNOPT 7.4-1.2):

* the evaluators raise once the wall-clock deadline has passed; pydrake turns that into a SNOPT
  user termination and re-raises, and the solve is ``time_limit`` with the last point
  evaluated. This is what normally stops a long solve, within one evaluation of the limit;
* SNOPT's own ``Time limit`` (INFO 34) is set too, but it counts the process's CPU time (a
  callback that sleeps is never stopped), only with ``Timing level`` > 0, and only between
  major iterations;
* SNOPT can spend minutes inside one QP subproblem without a single callback, where neither
  of those (nor a SIGALRM handler, which Python runs only between bytecodes) can act. So the
  total of minor iterations (``Iterations limit``) gets a budget sized from the time limit and
  the minor-iteration rate seen so far; reaching it (INFO 31) is reported as ``time_limit``.
  The limit can then be overrun, by at most about the budget's slack.

SNOPT's iteration count is not exposed by pydrake (``SnoptSolverDetails`` has info, xmul, F,
Fmul, solve_time), so each solve writes SNOPT's print file, at print level 0 (the exit summary
only), to a private temporary file and reads "No. of major iterations" from it; nothing is
printed to the console.

The package: :mod:`.status` (SNOPT's INFO codes and the status taxonomy), :mod:`.settings`,
:mod:`.evaluators` (CasADi blocks answered to pydrake as AutoDiffXd values, and the wall-clock
deadline) and :mod:`.refiner` (the MathematicalProgram built once, the solve, the budget).
"""

from refiners.snopt.refiner import NOT_INSTALLED, SnoptRefiner
from refiners.snopt.settings import SnoptSettings
from refiners.snopt.status import message_of, status_of

__all__ = ["NOT_INSTALLED", "SnoptRefiner", "SnoptSettings", "message_of", "status_of"]
