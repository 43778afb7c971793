"""How an optimal-control problem (:class:`bench.ocp.OptimalControlProblem`) becomes numbers:
the step function F with the running cost's quadrature, the batched torch rollout and
evaluation, and the multiple-shooting NLP.

Every function takes the problem as its first argument and uses only its public pieces
(dynamics, costs, constraints, settings) and :meth:`~bench.ocp.OptimalControlProblem.expressions`,
so one definition gives single shooting, multiple shooting and torch alike.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.backend import Ops, casadi_ops, flatten_casadi, torch_expand, torch_ops
from bench.nlp import LiftedNLP

State = list[Any]


# ---- F: one step, and the running cost over it ---------------------------------------------
def integrate(problem: Any, s: Sequence[Any], u: Sequence[Any], y: Sequence[Any], dt: Any,
              ops: Ops, with_cost: bool) -> tuple[State, Any]:
    """(s_{i+1}, the running cost's integral over the step, or None without ``with_cost``)
    by the problem's integrator: RK4 on the state with u held, the cost by RK4's quadrature
    dt/6 (L_1 + 2 L_2 + 2 L_3 + L_4) at the same stage states (L as one more state); or
    explicit Euler, s + dt f and dt L(s)."""
    f = problem.dynamics
    cost = problem.running_cost if with_cost else None
    if problem.settings.integrator == "euler":
        k1 = f(s, u, y, ops)
        nxt = [si + dt * ki for si, ki in zip(s, k1, strict=True)]
        return nxt, dt * cost(s, u, y, ops) if cost else None
    k1 = f(s, u, y, ops)
    s2 = [si + dt / 2 * ki for si, ki in zip(s, k1, strict=True)]
    k2 = f(s2, u, y, ops)
    s3 = [si + dt / 2 * ki for si, ki in zip(s, k2, strict=True)]
    k3 = f(s3, u, y, ops)
    s4 = [si + dt * ki for si, ki in zip(s, k3, strict=True)]
    k4 = f(s4, u, y, ops)
    nxt = [si + dt / 6 * (a + 2 * b + 2 * c + d)
           for si, a, b, c, d in zip(s, k1, k2, k3, k4, strict=True)]
    if not cost:
        return nxt, None
    stages = (cost(s, u, y, ops) + 2 * cost(s2, u, y, ops) + 2 * cost(s3, u, y, ops)
              + cost(s4, u, y, ops))
    return nxt, dt / 6 * stages


def total(items: list[Any]) -> Any:
    """The sum of the items (numbers, SX or tensors), in order."""
    out = items[0]
    for item in items[1:]:
        out = out + item
    return out


def path_items(problem: Any, nodes: list[State], y: Sequence[Any], ops: Ops,
               fn: Callable[..., list[Any]]) -> list[Any]:
    """Each path constraint of ``fn`` at every node of ``nodes``, one item per constraint
    (node order). With torch ``fn`` sees all nodes at once: components (B, nodes), y (B, 1)."""
    if not nodes:
        return []
    if ops.batched:
        import torch

        stacked = [torch.stack([node[c] for node in nodes], dim=1) for c in range(problem.nx)]
        batch, count = stacked[0].shape
        items = fn(stacked, [yi.unsqueeze(1) for yi in y], ops)
        return [torch.broadcast_to(torch.as_tensor(item, dtype=stacked[0].dtype),
                                   (batch, count)) for item in items]
    import casadi as ca

    per_node = [fn(node, y, ops) for node in nodes]
    return [ca.vertcat(*column) for column in zip(*per_node, strict=True)]


# ---- multiple shooting -----------------------------------------------------------------------
@dataclass
class Lifting:
    """The lifted states s_1..s_N and per-step running costs that the problem's simulation
    returns while its multiple-shooting NLP is built."""

    states: list[State]
    costs: list[Any]


_ACTIVE = threading.local()  # id(problem) -> Lifting, only while a lifted NLP is built


def active_lifting(problem: Any) -> Lifting | None:
    """The lifting in force for ``problem`` in this thread, or None (a plain rollout)."""
    return getattr(_ACTIVE, "by_problem", {}).get(id(problem))


@contextmanager
def lifted(problem: Any, lifting: Lifting) -> Iterator[None]:
    by_problem = getattr(_ACTIVE, "by_problem", None)
    if by_problem is None:
        by_problem = _ACTIVE.by_problem = {}
    by_problem[id(problem)] = lifting
    try:
        yield
    finally:
        del by_problem[id(problem)]


def lifted_nlp(problem: Any) -> LiftedNLP:
    """The multiple-shooting NLP of ``problem``: w = (x, s_1, ..., s_N), h = (the problem's
    equalities, then the defects s_i - F(s_{i-1}, u^i)). J, g and the problem's own h are
    ``problem.expressions`` evaluated while its simulation returns the lifted states, so
    nothing the problem returns there is lost."""
    import casadi as ca

    ops = casadi_ops()
    n, nx, horizon, k = problem.n, problem.nx, problem.horizon, problem.k
    x = ca.SX.sym("x", n)
    states = ca.SX.sym("s", horizon * nx)
    y = ca.SX.sym("y", k)
    xs, ys = [x[i] for i in range(n)], [y[j] for j in range(k)]
    t, controls = problem._split(xs)
    lifted_states = [[states[i * nx + c] for c in range(nx)] for i in range(horizon)]
    nodes = [problem.initial_state(ys, ops), *lifted_states]
    dt = t / horizon
    defects, costs = [], []
    for i, u in enumerate(controls):
        stepped, cost = problem._advance(nodes[i], u, ys, dt, ops, problem.has_running_cost)
        defects.extend(nodes[i + 1][c] - stepped[c] for c in range(nx))
        costs.append(cost)
    with lifted(problem, Lifting(states=lifted_states, costs=costs)):
        objective, ineq, eq = problem.expressions(xs, ys, ops)
    problem_eq = flatten_casadi(eq)
    lower, upper = problem.bounds()
    single = problem.symbolic()
    _, rolled, _ = problem._simulate([single.w[i] for i in range(n)],
                                     [single.y[j] for j in range(k)], ops)
    rollout_fn = ca.Function("rollout", [single.w, single.y],
                             [ca.vertcat(*[ca.vertcat(*node) for node in rolled[1:]])])
    return LiftedNLP(
        w=ca.vertcat(x, states), y=y, objective=ca.SX(objective), ineq=flatten_casadi(ineq),
        eq=ca.vertcat(problem_eq, *defects),
        lower=np.concatenate([lower, np.full(horizon * nx, -np.inf)]),
        upper=np.concatenate([upper, np.full(horizon * nx, np.inf)]),
        n_x=n, n_problem_eq=int(problem_eq.shape[0]), rollout_fn=rollout_fn,
    )


# ---- the batched torch path ----------------------------------------------------------------
# The same mathematics as the component-wise simulation, with the state held as one (nx, B)
# tensor between steps, so a step costs a few tensor operations instead of a few per state
# component (measured 2-3x faster V on the built-in problems; see
# benchmarks/violation_speed.py).

def _column(value: Any, like: Any) -> Any:
    """A (B,) tensor of ``like``'s batch, dtype and device from a tensor or a number."""
    import torch

    if torch.is_tensor(value) and value.shape == like.shape[:1]:
        return value
    return torch.as_tensor(value, dtype=like.dtype, device=like.device).expand(like.shape[0])


def batched_rollout(problem: Any, x: Any, y: Any) -> tuple[Any, Any, Any]:
    """(t (B,), states (B, N+1, nx), running cost (B,) or None) of candidates x (B, n) for
    parameters y (B, k)."""
    t, states, running = _rollout_component_major(problem, x, y)
    return t, states.permute(2, 0, 1), running


def _rollout_component_major(problem: Any, x: Any, y: Any) -> tuple[Any, Any, Any]:
    """:func:`batched_rollout` with the states as (N+1, nx, B).

    Every quantity is held component-major, a state as (nx, B): each component the problem's
    dynamics read is a contiguous row, so elementwise kernels run on contiguous memory and
    torch.compile vectorises along the batch (with (B, nx) rows it emitted scalar loops over
    strided loads: 2.5x slower compiled V + gradient on two-car at 1,024 rows, in a probe
    that timed both layouts in one process)."""
    import torch

    ops = torch_ops()
    batch, horizon = x.shape[0], problem.horizon
    columns = x.t().contiguous()                                 # (n, B)
    if problem.fixed_final_time:
        t = x.new_full((batch,), float(problem.settings.final_time))
    else:
        t = columns[0]
    controls = columns[problem._u_start:].reshape(horizon, problem.nu, batch)
    ys = list(y.t().contiguous().unbind(dim=0))

    def field(s: Any, u: list[Any]) -> Any:
        return torch.stack([_column(c, t) for c in problem.dynamics(list(s.unbind(dim=0)), u,
                                                                     ys, ops)], dim=0)

    def cost(s: Any, u: list[Any]) -> Any:
        return _column(problem.running_cost(list(s.unbind(dim=0)), u, ys, ops), t)

    s = torch.stack(problem._broadcast_initial(problem.initial_state(ys, ops), t, ops), dim=0)
    dt = (t / horizon).unsqueeze(0)
    half, sixth = dt / 2, dt / 6
    euler = problem.settings.integrator == "euler"
    with_cost = problem.has_running_cost
    running = x.new_zeros((batch,)) if with_cost else None
    nodes = [s]
    for i in range(horizon):
        u = list(controls[i].unbind(dim=0))
        k1 = field(s, u)
        if euler:
            if with_cost:
                running = running + dt[0] * cost(s, u)
            s = torch.addcmul(s, dt, k1)
        else:
            s2 = torch.addcmul(s, half, k1)
            k2 = field(s2, u)
            s3 = torch.addcmul(s, half, k2)
            k3 = field(s3, u)
            s4 = torch.addcmul(s, dt, k3)
            k4 = field(s4, u)
            if with_cost:
                stages = cost(s, u) + cost(s4, u) + 2 * (cost(s2, u) + cost(s3, u))
                running = running + sixth[0] * stages
            s = torch.addcmul(s, sixth, torch.add(k1 + k4, k2 + k3, alpha=2))
        nodes.append(s)
    return t, torch.stack(nodes, dim=0), running


def batched_evaluate(problem: Any, x: Any, y: Any) -> tuple[Any, Any, Any]:
    """(J (B,), g (B, l), h (B, m)) from the batched rollout: the constraints of every node in
    one call each, in the order of ``problem.expressions``. The path constraints see each
    state component as (nodes, B) and each parameter as (B,), component-major as the rollout
    holds them; g and h are returned as (B, l) and (B, m) views of that layout."""
    import torch

    ops = torch_ops()
    batch = x.shape[0]
    t, states, running = _rollout_component_major(problem, x, y)   # (N+1, nx, B)
    ys = list(y.t().contiguous().unbind(dim=0))                     # each (B,)
    final = list(states[-1].unbind(dim=0))                         # each (B,)

    def path(fn: Callable[..., list[Any]], nodes: Any) -> list[Any]:
        per_node = list(nodes.unbind(dim=1))                       # each (nodes, B)
        return [torch.broadcast_to(torch.as_tensor(item, dtype=x.dtype, device=x.device),
                                   per_node[0].shape)
                for item in fn(per_node, ys, ops)]

    def terminal(items: list[Any]) -> list[Any]:
        return [torch_expand(item, batch, x).unsqueeze(0) for item in items]

    ineq = (path(problem.path_inequalities, states)
            + terminal(problem.terminal_inequalities(final, ys, ops)))
    eq = (path(problem.path_equalities, states[1:])
          + terminal(problem.terminal_equalities(final, ys, ops)))
    objective = torch_expand(problem.terminal_cost(t, final, ys, ops), batch, x)
    if running is not None:
        objective = objective + running
    return (objective,
            torch.cat(ineq, dim=0).t() if ineq else x.new_zeros((batch, 0)),
            torch.cat(eq, dim=0).t() if eq else x.new_zeros((batch, 0)))
