"""Optimal-control problems: the structure the built-in problems share, for any plugin.

An optimal-control problem over N steps with zero-order-hold controls:

    x = (t, u^1, ..., u^N)   free final time, t in [t_min, t_max]  (the paper's x)
    x = (u^1, ..., u^N)      fixed final time T (``settings.final_time``); t = T
    s_0 = s0(y),   s_i = F(s_{i-1}, u^i; y, t/N)       F: RK4 (or Euler) on ds/dt = f(s, u; y)
    min  J = phi(t, s_N; y) + integral_0^t L(s, u; y) dt
    s.t. c(s_i; y) <= 0   at every node i = 0..N      (path inequalities, the start included)
         e(s_i; y) = 0    at every node i = 1..N      (path equalities; s_0 is given)
         c_N(s_N; y) <= 0,  e_N(s_N; y) = 0           (terminal inequalities and equalities)

Each u^i has ``nu`` components (step-major: x = (..., u^i_1, ..., u^i_nu, u^(i+1)_1, ...)),
held over step i, which lasts dt = t / N. By default phi = t and L = 0 (minimum time, the
paper's J); a subclass overrides :meth:`OptimalControlProblem.terminal_cost` and
:meth:`OptimalControlProblem.running_cost` for another objective. The running cost is
integrated along each step by the same rule as the state (RK4: the quadrature
dt/6 (L_1 + 2 L_2 + 2 L_3 + L_4) over RK4's stage states, i.e. L as an extra state), so
sum u^2 dt is exact for zero-order-hold controls.

A subclass gives the state and control names (and units), s0, f, the bounds of u and
whichever constraints it has; this class derives from them

* the flat NLP of eq. (1) in the problem's x (single shooting: what generators produce and V
  scores), evaluated by CasADi and by batched torch from one definition;
* the torch rollout (states at nodes 0..N);
* the multiple-shooting NLP, which is :meth:`Problem.expressions` itself evaluated with the
  states s_1..s_N as decision variables and the dynamics as equalities (see
  :meth:`OptimalControlProblem.multiple_shooting`): every objective term and constraint the
  problem has, equalities included, is in both transcriptions by construction.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from functools import cached_property
from typing import Any, ClassVar

import numpy as np

from bench import shooting
from bench.backend import Ops
from bench.nlp import LiftedNLP, SymbolicNLP, Transcription
from bench.ocp_description import OCPDescription
from bench.ocp_methods import take_methods
from bench.ocp_settings import ConstraintInfo, OCPSettings
from bench.problem import ConstraintGroup, Problem, Scene, XBlock

__all__ = ["ConstraintInfo", "LiftedNLP", "OCPSettings", "OptimalControlProblem", "Scene",
           "State"]

State = shooting.State


class OptimalControlProblem(OCPDescription, Problem):
    """Base of optimal-control problems with zero-order-hold controls (see the module).

    Attributes:
        state_names, control_names: names of the components of s and u, in order.
        state_units, control_units: their units, e.g. ``("m", "rad")`` (empty: none given);
            plots label their axes with them.
        time_unit: the unit of t (e.g. ``"s"``; empty: none given).
    """

    state_names: ClassVar[tuple[str, ...]]
    control_names: ClassVar[tuple[str, ...]]
    state_units: ClassVar[tuple[str, ...]] = ()
    control_units: ClassVar[tuple[str, ...]] = ()
    time_unit: ClassVar[str] = ""
    Settings: ClassVar[type[OCPSettings]] = OCPSettings
    settings: OCPSettings

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        take_methods(cls, OptimalControlProblem)  # older forms adapted, results checked

    # ---- what a subclass provides -------------------------------------------------------
    @abc.abstractmethod
    def initial_state(self, y: Sequence[Any], ops: Ops) -> State:
        """s_0 as a function of the parameters."""

    @abc.abstractmethod
    def dynamics(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any], ops: Ops) -> State:
        """The continuous-time right-hand side ds/dt = f(s, u; y).

        (The older form ``dynamics(s, u, ops)``, without y, is still accepted.)
        """

    @abc.abstractmethod
    def control_bounds(self) -> tuple[list[float], list[float]]:
        """Box bounds (lower, upper) of one control vector u^i."""

    def path_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """c(s; y) <= 0, imposed at every node 0..N (the start included); none by default.

        With torch each state component is ``(B, N+1)`` (all nodes at once) and each
        parameter ``(B, 1)``; with CasADi both are scalars (called once per node).
        """
        return []

    def terminal_inequalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """c_N(s_N; y) <= 0, imposed at the final node, one scalar per item; none by default."""
        return []

    def path_equalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """e(s; y) = 0, imposed at every node 1..N (s_0 = s0(y) is no decision, so it is
        left out); none by default. Shapes as :meth:`path_inequalities`, with N nodes."""
        return []

    def terminal_equalities(self, s: Sequence[Any], y: Sequence[Any], ops: Ops) -> list[Any]:
        """e_N(s_N; y) = 0 at the final node, one scalar per item; none by default."""
        return []

    def path_constraint_info(self) -> list[tuple[str, ...]]:
        """A :class:`ConstraintInfo` (or ``(name, formula[, family])``) per path inequality."""
        return []

    def terminal_constraint_info(self) -> list[tuple[str, ...]]:
        """A :class:`ConstraintInfo` per terminal inequality, in order."""
        return []

    def path_equality_info(self) -> list[tuple[str, ...]]:
        """A :class:`ConstraintInfo` per path equality, in order."""
        return []

    def terminal_equality_info(self) -> list[tuple[str, ...]]:
        """A :class:`ConstraintInfo` per terminal equality, in order."""
        return []

    def terminal_cost(self, t: Any, s_final: Sequence[Any], y: Sequence[Any], ops: Ops) -> Any:
        """phi(t, s_N; y), the terminal part of J; by default t (minimum final time).

        A problem whose J is a running cost alone (minimum effort) returns 0 here.
        """
        return t

    def running_cost(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any],
                     ops: Ops) -> Any:
        """L(s, u; y), integrated over [0, t] into J (none unless a subclass overrides it).

        Components are scalars with CasADi and ``(B,)`` tensors with torch.
        """
        return 0.0

    def scene(self, y: np.ndarray) -> Scene | None:
        """The instance as a planar picture, or None (the default): plots then draw the
        states and controls against time only."""
        return None

    # ---- final time, dimensions and layout ------------------------------------------------
    @property
    def fixed_final_time(self) -> bool:
        """Whether the final time is fixed (``settings.final_time``) rather than in x."""
        return self.settings.final_time is not None

    def final_time(self, x: np.ndarray) -> float:
        """t of candidate x: the first entry of x, or the fixed final time."""
        if self.fixed_final_time:
            return float(self.settings.final_time)
        return float(np.asarray(x).reshape(-1)[0])

    @property
    def has_running_cost(self) -> bool:
        """Whether J has an integral term (the subclass overrides :meth:`running_cost`)."""
        return type(self).running_cost is not OptimalControlProblem.running_cost

    @property
    def has_terminal_cost(self) -> bool:
        """Whether the subclass overrides :meth:`terminal_cost` (J is then not t alone)."""
        return type(self).terminal_cost is not OptimalControlProblem.terminal_cost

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

    @property
    def _u_start(self) -> int:
        """Index of u^1_1 in x: 0 with a fixed final time, 1 after t otherwise."""
        return 0 if self.fixed_final_time else 1

    def control_map(self, components: Mapping[int, tuple[int, float]]
                    ) -> dict[int, tuple[int, float, float]]:
        """The x entries of a :class:`bench.symmetry.Symmetry` that sets control component
        ``c`` to ``sign * u[source]`` at every step, for ``{c: (source, sign)}``."""
        out = {}
        for step in range(self.horizon):
            base = self._u_start + step * self.nu
            for c, (source, sign) in components.items():
                out[base + c] = (base + source, sign, 0.0)
        return out

    def x_layout(self) -> list[XBlock]:
        lower, upper = self.control_bounds()
        s = self.settings
        controls = XBlock(
            name="u", start=self._u_start, size=self.horizon * self.nu,
            shape=(self.horizon, self.nu), components=list(self.control_names),
            lower=list(lower), upper=list(upper),
            description="controls, step-major: u^1, ..., u^N, each held for t/N")
        if self.fixed_final_time:
            return [controls]
        return [XBlock(name="t", start=0, size=1, shape=(1,), components=["t"],
                       lower=[s.t_min], upper=[s.t_max], description="final time"), controls]

    def constraint_groups(self) -> list[ConstraintGroup]:
        """Path then terminal inequalities, path then terminal equalities, from the
        ``*_info`` entries (each a :class:`ConstraintInfo` or a plain tuple)."""
        n = self.horizon
        layout = [("ineq", self.path_constraint_info(), n + 1, f"every node 0..{n}"),
                  ("ineq", self.terminal_constraint_info(), 1, f"final node {n}"),
                  ("eq", self.path_equality_info(), n, f"every node 1..{n}"),
                  ("eq", self.terminal_equality_info(), 1, f"final node {n}")]
        out = []
        for kind, infos, count, where in layout:
            for raw in infos:
                info = ConstraintInfo(*raw)
                out.append(ConstraintGroup(name=info.name, kind=kind, count=count, where=where,
                                           formula=info.formula, family=info.family,
                                           relax=info.relax))
        return out

    # ---- the step function F --------------------------------------------------------------
    def step(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any], dt: Any,
             ops: Ops) -> State:
        """s_{i+1} = F(s_i, u^{i+1}; y, dt) with u held constant over the step."""
        return self._integrate(s, u, y, dt, ops, with_cost=False)[0]

    def _advance(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any], dt: Any,
                 ops: Ops, with_cost: bool) -> tuple[State, Any]:
        """(s_{i+1}, the running cost's integral over the step or None)."""
        if type(self).step is OptimalControlProblem.step:
            return self._integrate(s, u, y, dt, ops, with_cost)
        # A subclass's own step: its states, and the running cost by the trapezoidal rule
        # over the step's two ends (it has no stages we can see).
        nxt = self.step(s, u, y, dt, ops)
        if not with_cost:
            return nxt, None
        ends = self.running_cost(s, u, y, ops) + self.running_cost(nxt, u, y, ops)
        return nxt, dt / 2 * ends

    def _integrate(self, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any], dt: Any,
                   ops: Ops, with_cost: bool) -> tuple[State, Any]:
        """The built-in F (RK4 or Euler) and the running cost's quadrature by the same rule
        (:func:`bench.shooting.integrate`)."""
        return shooting.integrate(self, s, u, y, dt, ops, with_cost)

    def _split(self, x: Sequence[Any]) -> tuple[Any, list[list[Any]]]:
        """(t, [u^1, ..., u^N]) of x given as components."""
        nu, first = self.nu, self._u_start
        controls = [list(x[first + i * nu: first + (i + 1) * nu]) for i in range(self.horizon)]
        t = self.settings.final_time if self.fixed_final_time else x[0]
        return t, controls

    def _simulate(self, x: Sequence[Any], y: Sequence[Any],
                  ops: Ops) -> tuple[Any, list[State], list[Any]]:
        """(t, states at nodes 0..N, running cost of each step) of the candidate x.

        While the multiple-shooting NLP is being built, the states s_1..s_N are its decision
        variables instead of the rollout (see :meth:`multiple_shooting`).
        """
        t, controls = self._split(x)
        lifting = shooting.active_lifting(self)
        if lifting is not None and not ops.batched:
            initial = self.initial_state(y, ops)
            return t, [initial, *lifting.states], list(lifting.costs)
        dt = t / self.horizon
        nodes = [self._broadcast_initial(self.initial_state(y, ops), x[0], ops)]
        costs = []
        for u in controls:
            nxt, cost = self._advance(nodes[-1], u, y, dt, ops, self.has_running_cost)
            nodes.append(nxt)
            costs.append(cost)
        return t, nodes, costs

    # ---- the flat NLP of eq. (1) --------------------------------------------------------
    def expressions(
        self, x: Sequence[Any], y: Sequence[Any], ops: Ops
    ) -> tuple[Any, list[Any], list[Any]]:
        """J, g and h of the optimal-control problem (see the module docstring for which
        constraint sits at which node)."""
        t, nodes, costs = self._simulate(x, y, ops)
        final = nodes[-1]
        ineq = (shooting.path_items(self, nodes, y, ops, self.path_inequalities)
                + list(self.terminal_inequalities(final, y, ops)))
        eq = (shooting.path_items(self, nodes[1:], y, ops, self.path_equalities)
              + list(self.terminal_equalities(final, y, ops)))
        objective = self.terminal_cost(t, final, y, ops)
        if self.has_running_cost:
            objective = objective + shooting.total(costs)
        return objective, ineq, eq

    # ---- the batched torch path ------------------------------------------------------------
    # A subclass that overrides ``step`` or ``expressions`` keeps its own component-wise path
    # (Problem.evaluate_unchecked); otherwise V runs on one (B, nx) state tensor per step.

    def _vectorised(self) -> bool:
        cls = type(self)
        return (cls.step is OptimalControlProblem.step
                and cls.expressions is OptimalControlProblem.expressions)

    def _rollout_tensor(self, x: Any, y: Any) -> tuple[Any, Any, Any]:
        """(t (B,), states (B, N+1, nx), running cost (B,) or None): see
        :func:`bench.shooting.batched_rollout`."""
        return shooting.batched_rollout(self, x, y)

    def evaluate_unchecked(self, x: Any, y: Any) -> tuple[Any, Any, Any]:
        if not self._vectorised():
            return super().evaluate_unchecked(x, y)
        return shooting.batched_evaluate(self, x, y)

    def _broadcast_initial(self, s0: State, like: Any, ops: Ops) -> State:
        if not ops.batched:
            return s0
        import torch

        return [torch.as_tensor(c, dtype=like.dtype, device=like.device).expand_as(like)
                for c in s0]

    # ---- rollout ------------------------------------------------------------------------
    def rollout(self, x: Any, y: Any) -> Any:
        """States at nodes 0..N, shape (B, N+1, nx); numpy in gives numpy out."""
        import torch

        from bench.backend import torch_ops

        as_numpy = isinstance(x, np.ndarray)
        xt, yt = self._check_batch(x, y)
        if type(self).step is OptimalControlProblem.step:
            states = self._rollout_tensor(xt, yt)[1]
        else:
            ops = torch_ops()
            _, nodes, _ = self._simulate(list(xt.unbind(dim=1)), list(yt.unbind(dim=1)), ops)
            states = torch.stack([torch.stack(node, dim=1) for node in nodes], dim=1)
        return states.detach().numpy() if as_numpy else states

    def node_times(self, x: np.ndarray) -> np.ndarray:
        """t_i = i t / N of nodes 0..N for candidate x, shape (N+1,)."""
        return np.linspace(0.0, self.final_time(x), self.horizon + 1)

    def controls(self, x: np.ndarray) -> np.ndarray:
        """The controls of candidate x as (N, nu): row i is u^(i+1), held over step i+1."""
        return np.asarray(x, float).reshape(-1)[self._u_start:].reshape(self.horizon, self.nu)

    # ---- the lifted (multiple-shooting) NLP ---------------------------------------------
    def nlp(self, transcription: Transcription = "single_shooting") -> SymbolicNLP:
        """The lifted NLP for ``multiple_shooting``, the problem's x for ``single_shooting``."""
        if transcription == "multiple_shooting":
            return self.multiple_shooting()
        return self.symbolic()

    def multiple_shooting(self) -> LiftedNLP:
        """The same NLP with the states s_1..s_N lifted into the decision vector.

        w = (x, s_1, ..., s_N); h = (the problem's own equalities, then the defects
        s_i - F(s_{i-1}, u^i; y, dt) of every step). J, g and the problem's equalities are
        :meth:`expressions` itself, evaluated with the lifted states standing for the
        rollout, so whatever a problem returns there (a subclass that overrides
        ``expressions`` and adds items included) is kept; only the rollout is replaced.
        """
        return self._multiple_shooting

    @cached_property
    def _multiple_shooting(self) -> LiftedNLP:
        return shooting.lifted_nlp(self)
