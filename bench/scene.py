"""The planar-scene kit: what a plot of one instance of a problem in the plane draws, and how.

A problem whose instances live in the plane (obstacles, goals, moving bodies) returns a
:class:`Scene` from :meth:`bench.problem.Problem.scene`; the run's pictures, the report's
per-instance view and ``bench solve --plot`` then draw it through the methods here. A problem
without one returns None and is drawn against time. matplotlib is imported by the drawing
methods alone, so declaring a scene costs a plugin nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Scene:
    """What a planar plot of one instance draws: obstacles and goals as discs, the moving
    bodies' paths.

    ``bodies`` gives, for each body, the state indices of its (horizontal, vertical)
    coordinates; ``labels`` the two axes' labels (default: those states' names and units);
    ``note`` a few words under the title (e.g. that the picture is a projection).
    """

    bodies: list[tuple[int, int]]
    body_radius: float = 0.0
    obstacles: list[tuple[float, float, float]] = field(default_factory=list)
    goals: list[tuple[float, float, float]] = field(default_factory=list)
    limits: tuple[float, float, float, float] | None = None
    labels: tuple[str, str] | None = None
    note: str = ""

    def draw(self, ax: Any) -> None:
        """The obstacles (grey) and goals (green) on the matplotlib axes ``ax``."""
        from matplotlib.patches import Circle

        for cx, cy, r in self.obstacles:
            ax.add_patch(Circle((cx, cy), r, color="0.6", alpha=0.8))
        for gx, gy, r in self.goals:
            ax.add_patch(Circle((gx, gy), max(r, 0.05), color="tab:green", alpha=0.6))

    def paths(self, ax: Any, states: np.ndarray, **style: Any) -> None:
        """Every body's path of each rolled-out trajectory in ``states`` (B, N+1, nx)."""
        for path in states:
            for ix, iy in self.bodies:
                ax.plot(path[:, ix], path[:, iy], **style)

    def frame(self, ax: Any, state_names: Sequence[str] | None = None) -> None:
        """Limits, equal aspect, the axes' labels (``labels``, else every body's coordinate
        from ``state_names``: two cars give "p_x1, p_x2") and the note."""
        if self.limits:
            ax.set_xlim(self.limits[:2])
            ax.set_ylim(self.limits[2:])
        ax.set_aspect("equal")
        labels = self.labels
        if labels is None and state_names is not None and self.bodies:
            labels = tuple(", ".join(dict.fromkeys(state_names[body[axis]]
                                                   for body in self.bodies))
                           for axis in (0, 1))
        if labels:
            ax.set_xlabel(labels[0])
            ax.set_ylabel(labels[1])
        if self.note:
            ax.set_title(self.note, fontsize=8)
