"""trajbench-parking: a second example problem plugin distributed outside trajbench.

It registers :class:`~trajbench_parking.problem.Parking` as the problem ``parking`` through
the ``bench.problems`` entry-point group (see pyproject.toml).
"""

from trajbench_parking.problem import Parking, ParkingSettings

__all__ = ["Parking", "ParkingSettings"]
