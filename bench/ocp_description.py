"""How an optimal-control problem describes itself (``bench describe``, the plots' labels):
a mixin of :class:`bench.ocp.OptimalControlProblem`. The initial state and the dynamics are
shown as the problem wrote them: its own ``initial_state`` and ``dynamics`` evaluated on
CasADi symbols named after its states, controls and parameters."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from bench.backend import casadi_ops


class OCPDescription:
    """``describe``, ``formulas`` and the labels of an optimal-control problem."""

    # provided by OptimalControlProblem
    settings: Any
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    state_units: tuple[str, ...]
    control_units: tuple[str, ...]
    time_unit: str
    horizon: int
    nx: int
    nu: int
    fixed_final_time: bool
    has_running_cost: bool
    has_terminal_cost: bool

    def cost_formula(self) -> str:
        """J in words, for ``bench describe``."""
        if not self.has_running_cost and not self.has_terminal_cost:
            return "J = t (minimum final time)"
        return "J = phi(t, s_N; y) + integral of L(s, u; y) dt (see the problem's docstring)"

    def integrator_description(self) -> str:
        name = {"rk4": "classical RK4 on the state", "euler": "explicit Euler"}
        n = self.horizon
        if self.fixed_final_time:
            big_t = float(self.settings.final_time)
            step = f"dt = T / N = {big_t:g} / {n} = {big_t / n:g}{_unit(self.time_unit)}"
        else:
            step = f"dt = t / {n}"
        return f"{name[self.settings.integrator]}, zero-order-hold controls, {step}"

    def final_time_description(self) -> str:
        s = self.settings
        if self.fixed_final_time:
            return f"fixed, t = {s.final_time:g}{_unit(self.time_unit)}; x = (u^1, ..., u^N)"
        return (f"free, t in [{s.t_min:g}, {s.t_max:g}]{_unit(self.time_unit)}; "
                "x = (t, u^1, ..., u^N)")

    def state_labels(self) -> list[str]:
        """``name [unit]`` of each state component, for plots."""
        return _labels(self.state_names, self.state_units)

    def control_labels(self) -> list[str]:
        """``name [unit]`` of each control component, for plots."""
        return _labels(self.control_names, self.control_units)

    def time_label(self) -> str:
        return f"t [{self.time_unit}]" if self.time_unit else "t"

    def initial_state_formulas(self) -> list[str]:
        """``name_0 = expression in y`` for each state component, from ``initial_state``."""
        _, _, y = self._symbols()
        s0 = self.initial_state(y, casadi_ops())  # type: ignore[attr-defined]
        return [f"{name}_0 = {_text(value)}" for name, value in zip(self.state_names, s0,
                                                                     strict=True)]

    def dynamics_formulas(self) -> list[str]:
        """``d name/dt = expression`` for each state component, from ``dynamics``."""
        s, u, y = self._symbols()
        f = self.dynamics(s, u, y, casadi_ops())  # type: ignore[attr-defined]
        return [f"d{name}/dt = {_text(value)}" for name, value in zip(self.state_names, f,
                                                                       strict=True)]

    def _symbols(self) -> tuple[list[Any], list[Any], list[Any]]:
        """CasADi symbols named after the states, the controls and the parameters."""
        import casadi as ca

        params = [p.name for p in self.param_space()]  # type: ignore[attr-defined]
        return ([ca.SX.sym(name) for name in self.state_names],
                [ca.SX.sym(name) for name in self.control_names],
                [ca.SX.sym(name) for name in params])

    def describe(self) -> dict[str, Any]:
        info = super().describe()  # type: ignore[misc]
        info["integrator"] = self.integrator_description()
        info["horizon"] = self.horizon
        info["final_time"] = self.final_time_description()
        info["states"] = list(self.state_names)
        info["controls"] = list(self.control_names)
        info["state_units"] = list(self.state_units) or [""] * self.nx
        info["control_units"] = list(self.control_units) or [""] * self.nu
        info["time_unit"] = self.time_unit
        info["initial_state"] = self.initial_state_formulas()
        info["dynamics"] = self.dynamics_formulas()
        return info

    def formulas(self) -> dict[str, str]:
        relax = self.settings.violation_relax
        groups = self.constraint_groups()  # type: ignore[attr-defined]
        own = {g.relax for g in groups if g.relax is not None}
        relaxation = f"{relax:g}" + (" unless a constraint group sets its own" if own else "")
        return {
            "objective": self.cost_formula(),
            "final time": self.final_time_description(),
            "initial state": "; ".join(self.initial_state_formulas()),
            "dynamics": "; ".join(self.dynamics_formulas()) + " (zero-order-hold u); "
            f"s_i = F(s_(i-1), u^i; y, dt): {self.integrator_description()}",
            "constraints": "path inequalities at every node 0..N (the start included), path "
            "equalities at nodes 1..N, terminal inequalities and equalities at node N; see the "
            "constraint groups",
            "violation": (
                f"V = sum of max(0, g - r) over the inequalities + sum of max(0, |h| - r) over "
                f"the equalities, r = {relaxation}; feasible when V < "
                f"{self.settings.feasibility_tol:g}. Control and time bounds are box bounds of "
                "x, not part of V."
            ),
        }


def _text(value: Any) -> str:
    """A component as the problem wrote it: CasADi's expression, or the number."""
    if isinstance(value, float | int):
        return f"{value:g}"
    return str(value)


def _unit(unit: str) -> str:
    return f" {unit}" if unit else ""


def _labels(names: Sequence[str], units: Sequence[str]) -> list[str]:
    units = list(units) or [""] * len(names)
    return [f"{name} [{unit}]" if unit else name for name, unit in zip(names, units,
                                                                       strict=True)]
