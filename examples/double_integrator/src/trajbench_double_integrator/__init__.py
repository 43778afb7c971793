"""trajbench-double-integrator: an example problem plugin distributed outside trajbench.

It registers :class:`~trajbench_double_integrator.problem.DoubleIntegrator` as the problem
``double_integrator`` through the ``bench.problems`` entry-point group (see pyproject.toml).
"""

from trajbench_double_integrator.problem import DoubleIntegrator, DoubleIntegratorSettings

__all__ = ["DoubleIntegrator", "DoubleIntegratorSettings"]
