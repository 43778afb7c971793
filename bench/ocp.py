"""Optimal-control structure shared by the paper's problems.

A free-final-time optimal-control problem over N steps with zero-order-hold controls:

    x = (t, u^1, ..., u^N)                      the paper's decision vector
    s_0 = s0(y),   s_{i+1} = F(s_i, u^{i+1}, t/N)   (RK4 or explicit Euler on ds/dt = f(s, u))
    min J = t      s.t.  c(s_i; y) <= 0 at every node i = 0..N,  c_N(s_N; y) <= 0

A subclass gives the state and control names, s0, f, the path and terminal constraints and
the bounds; this class derives from them the flat NLP of eq. (1) in the paper's x (single
shooting, what the generators produce and V scores), the torch rollout, and a lifted
multiple-shooting NLP whose states are decision variables (sparse; what refiners solve
fastest). Both transcriptions use the same step function F, so V and the NLP agree.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from functools import cached_property
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from bench.backend import Ops, casadi_ops
from bench.nlp import LiftedNLP, SymbolicNLP, Transcription
from bench.problem import ConstraintGroup, Problem, ProblemSettings, Scene, XBlock

__all__ = ["LiftedNLP", "OCPSettings", "OptimalControlProblem", "Scene", "State"]

State = list[Any]


class OCPSettings(ProblemSettings):
    """Settings of an optimal-control problem: horizon, final-time bounds, integrator."""

    horizon: int = Field(..., ge=1, le=10_000, description="Number of control steps N.")
    t_min: float = Field(..., gt=0.0, description="Lower bound of the final time t.")
    t_max: float = Field(..., gt=0.0, description="Upper bound of the final time t.")
    integrator: Literal["rk4", "euler"] = Field(
        "rk4",
        description="Step F: classical RK4 on the state with zero-order-hold controls, or "
        "explicit Euler; dt = t / N.",
    )

    @model_validator(mode="after")
    def _time_bounds_ordered(self) -> OCPSettings:
        # Checked here as well as in Field(...) so a subclass that re-declares a field with a
        # new default keeps the rule.
        if self.horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {self.horizon}")
        if self.t_min <= 0:
            raise ValueError(f"t_min must be positive, got {self.t_min}")
        if self.t_min >= self.t_max:
            raise ValueError(f"t_min ({self.t_min}) must be below t_max ({self.t_max})")
        return self


class OptimalControlProblem(Problem):
    """Base of free-final-time optimal-control problems with zero-order-hold controls."""

    state_names: ClassVar[tuple[str, ...]]
    control_names: ClassVar[tuple[str, ...]]
    Settings: ClassVar[type[OCPSettings]] = OCPSettings
    settings: OCPSettings

    # ---- what a subclass provides -------------------------------------------------------
    @abc.abstractmethod
    def initial_state(self, y: Sequence[Any], ops: Ops) -> State:
        """s_0 as a function of the parameters."""

    @abc.abstractmethod
    def dynamics(self, s: Sequence[Any], u: Sequence[Any], ops: Ops) -> State:
        """The continuous-time right-hand side ds/dt = f(s, u)."""

    @abc.abstractmethod
    def control_bounds(self) -> tuple[list[float], list[float]]:
        """Box bounds (lower, upper) of one control vector u^i."""

    @abc.abstractmethod
    def path_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """c(s; y) <= 0, imposed at every node 0..N (the start included)."""

    @abc.abstractmethod
    def terminal_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """c_N(s_N; y) <= 0, imposed at the final node."""

    @abc.abstractmethod
    def path_constraint_info(self) -> list[tuple[str, ...]]:
        """(name, formula in words) of each path inequality, in order; a third entry names
        the family the tables group it under (default: its name)."""

    @abc.abstractmethod
    def terminal_constraint_info(self) -> list[tuple[str, ...]]:
        """(name, formula in words[, family]) of each terminal inequality, in order."""

    def cost(self, t: Any, s_final: Sequence[Any], y: Sequence[Any], ops: Ops) -> Any:
        """J; minimum final time unless a subclass says otherwise."""
        return t

    def scene(self, y: np.ndarray) -> Scene:
        """The instance as a picture; by default one body at state indices (0, 1)."""
        return Scene(bodies=[(0, 1)])

    def final_time(self, x: np.ndarray) -> float:
        """t, the first entry of x."""
        return float(np.asarray(x).reshape(-1)[0])

    def cost_formula(self) -> str:
        return "J = t (minimum final time)"

    # ---- dimensions and layout ----------------------------------------------------------
    @property
    def horizon(self) -> int:
        """Number of control steps N (nodes 0..N)."""
        return self.settings.horizon

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.control_names)

    def x_layout(self) -> list[XBlock]:
        lower, upper = self.control_bounds()
        s = self.settings
        return [
            XBlock(name="t", start=0, size=1, shape=(1,), components=["t"],
                   lower=[s.t_min], upper=[s.t_max], description="final time"),
            XBlock(name="u", start=1, size=self.horizon * self.nu,
                   shape=(self.horizon, self.nu), components=list(self.control_names),
                   lower=list(lower), upper=list(upper),
                   description="controls, step-major: u^1, ..., u^N, each held for t/N"),
        ]

    def constraint_groups(self) -> list[ConstraintGroup]:
        """Path groups then terminal groups, from the ``*_constraint_info`` entries (each
        ``(name, formula)`` or ``(name, formula, family)``)."""
        nodes = self.horizon + 1
        path = [ConstraintGroup(name=info[0], kind="ineq", count=nodes,
                                where=f"every node 0..{self.horizon}", formula=info[1],
                                family=info[2] if len(info) > 2 else "")
                for info in self.path_constraint_info()]
        terminal = [ConstraintGroup(name=info[0], kind="ineq", count=1,
                                    where=f"final node {self.horizon}", formula=info[1],
                                    family=info[2] if len(info) > 2 else "")
                    for info in self.terminal_constraint_info()]
        return path + terminal

    # ---- the step function F --------------------------------------------------------------
    def step(self, s: Sequence[Any], u: Sequence[Any], dt: Any, ops: Ops) -> State:
        """s_{i+1} = F(s_i, u_i, dt) with u held constant over the step."""
        f = self.dynamics
        if self.settings.integrator == "euler":
            return [si + dt * ki for si, ki in zip(s, f(s, u, ops), strict=True)]
        k1 = f(s, u, ops)
        k2 = f([si + dt / 2 * ki for si, ki in zip(s, k1, strict=True)], u, ops)
        k3 = f([si + dt / 2 * ki for si, ki in zip(s, k2, strict=True)], u, ops)
        k4 = f([si + dt * ki for si, ki in zip(s, k3, strict=True)], u, ops)
        return [si + dt / 6 * (a + 2 * b + 2 * c + d)
                for si, a, b, c, d in zip(s, k1, k2, k3, k4, strict=True)]

    def _split(self, x: Sequence[Any]) -> tuple[Any, list[list[Any]]]:
        nu = self.nu
        controls = [list(x[1 + i * nu: 1 + (i + 1) * nu]) for i in range(self.horizon)]
        return x[0], controls

    def _simulate(self, x: Sequence[Any], y: Sequence[Any], ops: Ops) -> tuple[Any, list[State]]:
        """(t, states at nodes 0..N) of the candidate x, in components."""
        t, controls = self._split(x)
        dt = t / self.horizon
        nodes = [self._broadcast_initial(self.initial_state(y, ops), t, ops)]
        for u in controls:
            nodes.append(self.step(nodes[-1], u, dt, ops))
        return t, nodes

    # ---- the flat NLP of eq. (1) --------------------------------------------------------
    def expressions(
        self, x: Sequence[Any], y: Sequence[Any], ops: Ops
    ) -> tuple[Any, list[Any], list[Any]]:
        t, nodes = self._simulate(x, y, ops)
        ineq = self._path_items(nodes, y, ops) + self.terminal_inequalities(nodes[-1], y, ops)
        return self.cost(t, nodes[-1], y, ops), ineq, []

    # ---- the batched torch path ------------------------------------------------------------
    # The same mathematics as ``_simulate``/``expressions``, with the state held as one
    # (B, nx) tensor between steps, so a step costs a few tensor operations instead of a few
    # per state component (measured 2-3x faster V on the built-in problems; see
    # benchmarks/violation_speed.py). A subclass that overrides ``step`` or ``expressions``
    # keeps its own component-wise path.

    def _vectorised(self) -> bool:
        cls = type(self)
        return (cls.step is OptimalControlProblem.step
                and cls.expressions is OptimalControlProblem.expressions)

    def _field(self, s: Any, u: list[Any], ops: Ops) -> Any:
        """f(s, u) for s (B, nx) and u's components (B,), as a (B, nx) tensor."""
        import torch

        out = self.dynamics(list(s.unbind(dim=1)), u, ops)
        return torch.stack([c if torch.is_tensor(c) and c.shape == s.shape[:1]
                            else torch.as_tensor(c, dtype=s.dtype, device=s.device)
                            .expand(s.shape[0]) for c in out], dim=1)

    def _rollout_tensor(self, x: Any, y: Any) -> tuple[Any, Any]:
        """(t (B,), states (B, N+1, nx)) of candidates x (B, n) for parameters y (B, k)."""
        import torch

        from bench.backend import torch_ops

        ops = torch_ops()
        batch = x.shape[0]
        t = x[:, 0]
        controls = x[:, 1:].reshape(batch, self.horizon, self.nu)
        s = torch.stack(self._broadcast_initial(self.initial_state(list(y.unbind(dim=1)), ops),
                                                t, ops), dim=1)
        dt = (t / self.horizon).unsqueeze(1)
        euler = self.settings.integrator == "euler"
        half, sixth = dt / 2, dt / 6
        nodes = [s]
        for i in range(self.horizon):
            u = list(controls[:, i].unbind(dim=1))
            k1 = self._field(s, u, ops)
            if euler:
                s = torch.addcmul(s, dt, k1)
            else:
                k2 = self._field(torch.addcmul(s, half, k1), u, ops)
                k3 = self._field(torch.addcmul(s, half, k2), u, ops)
                k4 = self._field(torch.addcmul(s, dt, k3), u, ops)
                s = torch.addcmul(s, sixth, torch.add(k1 + k4, k2 + k3, alpha=2))
            nodes.append(s)
        return t, torch.stack(nodes, dim=1)

    def _evaluate_torch(self, x: Any, y: Any) -> tuple[Any, Any, Any]:
        if not self._vectorised():
            return super()._evaluate_torch(x, y)
        import torch

        from bench.backend import torch_expand, torch_ops

        ops = torch_ops()
        batch = x.shape[0]
        t, states = self._rollout_tensor(x, y)
        ys = list(y.unbind(dim=1))
        per_node = list(states.unbind(dim=2))                      # each (B, N+1)
        final = list(states[:, -1].unbind(dim=1))                  # each (B,)
        path = self.path_inequalities(per_node, [yi.unsqueeze(1) for yi in ys], ops)
        shape = per_node[0].shape
        columns = [torch.broadcast_to(torch.as_tensor(item, dtype=x.dtype, device=x.device),
                                      shape) for item in path]
        columns += [torch_expand(item, batch, x).unsqueeze(1)
                    for item in self.terminal_inequalities(final, ys, ops)]
        ineq = torch.cat(columns, dim=1) if columns else x.new_zeros((batch, 0))
        objective = torch_expand(self.cost(t, final, ys, ops), batch, x)
        return objective, ineq, x.new_zeros((batch, 0))

    def _broadcast_initial(self, s0: State, like: Any, ops: Ops) -> State:
        if not ops.batched:
            return s0
        import torch

        return [torch.as_tensor(c, dtype=like.dtype, device=like.device).expand_as(like)
                for c in s0]

    def _path_items(self, nodes: list[State], y: Sequence[Any], ops: Ops) -> list[Any]:
        """Each path inequality at every node, as one item per constraint (node order)."""
        if ops.batched:
            import torch

            stacked = [torch.stack([node[c] for node in nodes], dim=1) for c in range(self.nx)]
            batch, count = stacked[0].shape
            per_node_y = [yi.unsqueeze(1) for yi in y]
            items = self.path_inequalities(stacked, per_node_y, ops)
            return [torch.broadcast_to(torch.as_tensor(item, dtype=stacked[0].dtype),
                                       (batch, count)) for item in items]
        import casadi as ca

        per_node = [self.path_inequalities(node, y, ops) for node in nodes]
        return [ca.vertcat(*column) for column in zip(*per_node, strict=True)]

    # ---- rollout ------------------------------------------------------------------------
    def rollout(self, x: Any, y: Any) -> Any:
        """States at nodes 0..N, shape (B, N+1, nx); numpy in gives numpy out."""
        import torch

        from bench.backend import torch_ops

        as_numpy = isinstance(x, np.ndarray)
        xt, yt = self._check_batch(x, y)
        if self.step.__func__ is OptimalControlProblem.step:
            _, states = self._rollout_tensor(xt, yt)
        else:
            ops = torch_ops()
            _, nodes = self._simulate(list(xt.unbind(dim=1)), list(yt.unbind(dim=1)), ops)
            states = torch.stack([torch.stack(node, dim=1) for node in nodes], dim=1)
        return states.detach().numpy() if as_numpy else states

    # ---- the lifted (multiple-shooting) NLP ---------------------------------------------
    def nlp(self, transcription: Transcription = "single_shooting") -> SymbolicNLP:
        """The lifted NLP for ``multiple_shooting``, the paper's x for ``single_shooting``."""
        if transcription == "multiple_shooting":
            return self.multiple_shooting()
        return self.symbolic()

    def multiple_shooting(self) -> LiftedNLP:
        """The same NLP with the states s_1..s_N lifted into the decision vector."""
        return self._multiple_shooting

    @cached_property
    def _multiple_shooting(self) -> LiftedNLP:
        import casadi as ca

        ops = casadi_ops()
        n, nx, horizon = self.n, self.nx, self.horizon
        x = ca.SX.sym("x", n)
        states = ca.SX.sym("s", horizon * nx)
        y = ca.SX.sym("y", self.k)
        ys = [y[j] for j in range(self.k)]
        t, controls = self._split([x[i] for i in range(n)])
        nodes = [self.initial_state(ys, ops)] + [
            [states[i * nx + c] for c in range(nx)] for i in range(horizon)
        ]
        dt = t / horizon
        defects = []
        for i, u in enumerate(controls):
            stepped = self.step(nodes[i], u, dt, ops)
            defects.extend(nodes[i + 1][c] - stepped[c] for c in range(nx))
        ineq = self._path_items(nodes, ys, ops) + self.terminal_inequalities(nodes[-1], ys, ops)
        lower, upper = self.bounds()
        single = self.symbolic()
        _, rolled = self._simulate([single.w[i] for i in range(n)],
                                   [single.y[j] for j in range(self.k)], ops)
        rollout_fn = ca.Function(
            "rollout", [single.w, single.y],
            [ca.vertcat(*[ca.vertcat(*node) for node in rolled[1:]])],
        )
        return LiftedNLP(
            w=ca.vertcat(x, states),
            y=y,
            objective=ca.SX(self.cost(t, nodes[-1], ys, ops)),
            ineq=ca.vertcat(*ineq),
            eq=ca.vertcat(*defects),
            lower=np.concatenate([lower, np.full(horizon * nx, -np.inf)]),
            upper=np.concatenate([upper, np.full(horizon * nx, np.inf)]),
            n_x=n,
            rollout_fn=rollout_fn,
        )

    # ---- description ----------------------------------------------------------------------
    def integrator_description(self) -> str:
        name = {"rk4": "classical RK4 on the state", "euler": "explicit Euler"}
        return (f"{name[self.settings.integrator]}, zero-order-hold controls, "
                f"dt = t / {self.horizon}")

    def describe(self) -> dict[str, Any]:
        info = super().describe()
        info["integrator"] = self.integrator_description()
        info["horizon"] = self.horizon
        info["states"] = list(self.state_names)
        info["controls"] = list(self.control_names)
        return info

    def formulas(self) -> dict[str, str]:
        return {
            "objective": self.cost_formula(),
            "dynamics": f"s_(i+1) = F(s_i, u^(i+1), t/N), {self.integrator_description()}",
            "constraints": "path inequalities at every node 0..N (the start included), "
            "terminal inequalities at node N; see the constraint groups",
            "violation": (
                f"V = sum over all inequalities of max(0, g - {self.settings.violation_relax:g})"
                f"; feasible when V < {self.settings.feasibility_tol:g}. Control and time "
                "bounds are box bounds of x, not part of V."
            ),
        }

