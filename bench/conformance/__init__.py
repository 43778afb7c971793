"""The conformance suite: what every problem, generator and refiner must do, shipped with
trajbench so a plugin's author checks it without this repository (``bench check NAME``).

Each check is a plain function (:mod:`.problems`, :mod:`.generators`, :mod:`.refiners`) that
passes, fails with a message naming what is wrong, or is skipped with a reason;
:func:`check_plugin` runs them all on one plugin and returns a :class:`Report`. Generators
and refiners are checked on :class:`ReferenceTransfer` unless a problem is named: a small
optimal-control problem with a running cost, a fixed final time, y in the dynamics, path and
terminal equalities, and an optimum known in closed form. trajbench's own tests call the same
checks (tests/test_problem_conformance.py and tests/test_plugin_conformance.py).

From Python, a plugin's own test suite can run them on a class before it is installed::

    from bench.conformance import check_plugin
    report = check_plugin("problem", MyProblem)
    assert report.ok, report.to_dict()
"""

from bench.conformance.core import Check, CheckResult, Report, Skip, run_check
from bench.conformance.reference import ReferenceTransfer
from bench.conformance.suite import check_plugin, checks

__all__ = ["Check", "CheckResult", "ReferenceTransfer", "Report", "Skip", "check_plugin",
           "checks", "run_check"]
