"""How the core takes the methods an optimal-control problem writes: each call of a subclass's
own ``dynamics``, ``initial_state``, costs and constraints is checked where it returns, so a
mistake in a plugin is one line in the plugin's words ("problem 'rover': dynamics returned 3
components; state_names has 4") instead of an error deep in the integrator or the solver;
an exception the method raises becomes a :class:`~bench.errors.PluginError` that names the
problem and the method, the plugin's own exception chained (``BENCH_TRACEBACK=1`` shows its
frames). Two older forms of the methods are adapted first.
"""

from __future__ import annotations

import functools
import inspect
import warnings
from collections.abc import Callable
from typing import Any

from bench.backend import Ops
from bench.errors import BenchError, PluginError, first_line

# method -> what its result must be: "state" (nx components), a ``*_info`` method whose
# entries its items must match one for one, or "cost" (one number per candidate)
CHECKED: dict[str, str] = {
    "initial_state": "state",
    "dynamics": "state",
    "path_inequalities": "path_constraint_info",
    "terminal_inequalities": "terminal_constraint_info",
    "path_equalities": "path_equality_info",
    "terminal_equalities": "terminal_equality_info",
    "running_cost": "cost",
    "terminal_cost": "cost",
}


def take_methods(cls: type, base: type) -> None:
    """Adapt the older forms of ``cls``'s own methods, then wrap each of its own
    :data:`CHECKED` methods in the check of its result (once per class). A method that is
    ``base``'s own default (``running_cost = OptimalControlProblem.running_cost``) is left as
    it is: the core tells by identity that a problem kept a default."""
    _adapt_legacy_methods(cls)
    for name, expect in CHECKED.items():
        method = cls.__dict__.get(name)
        if callable(method) and not getattr(method, "__isabstractmethod__", False) \
                and method is not base.__dict__.get(name) \
                and not getattr(method, "_bench_checked", False):
            setattr(cls, name, _checked(method, name, expect))


def _checked(method: Callable[..., Any], name: str, expect: str) -> Callable[..., Any]:
    @functools.wraps(method)
    def wrapper(self: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            out = method(self, *args, **kwargs)
        except BenchError:
            raise
        except Exception as err:  # the plugin's own code: any exception, blamed on it
            raise PluginError(f"problem '{self.name}': {name} raised {first_line(err)}") \
                from err
        wrong = _mismatch(self, out, expect)
        if wrong:
            raise PluginError(f"problem '{self.name}': {name} {wrong}")
        return out

    wrapper._bench_checked = True  # type: ignore[attr-defined]
    return wrapper


def _mismatch(problem: Any, out: Any, expect: str) -> str | None:
    """What is wrong with a method's result ``out``, in the plugin's words, or None."""
    if expect == "cost":
        if isinstance(out, (list, tuple, dict)):
            return (f"returned a {type(out).__name__} of {len(out)} items; a cost is one "
                    "number (a scalar, or one value per candidate with torch)")
        size = _size(out)
        shape = getattr(out, "shape", ())
        if size is not None and size != 1 and len(tuple(shape)) > 1 and shape[-1] != 1:
            return f"returned an array of shape {tuple(shape)}; a cost is one number"
        return None
    if isinstance(out, (list, tuple)):
        count = len(out)
    elif hasattr(out, "shape") and len(tuple(out.shape)) >= 1 and not _is_casadi(out):
        count = int(out.shape[0])
    elif _is_casadi(out):
        count = int(out.numel())
    else:
        return f"returned {type(out).__name__}, not a list of components"
    if expect == "state":
        if count != problem.nx:
            return (f"returned {count} components; state_names has {problem.nx} "
                    f"({', '.join(problem.state_names)})")
        return None
    declared = _declared(problem, expect)
    if count != declared:
        return (f"returned {count} item{'s' if count != 1 else ''}; {expect}() declares "
                f"{declared} (one entry per constraint, in order)")
    return None


def _declared(problem: Any, info: str) -> int:
    """len(problem.<info>()), computed once per problem (its settings are frozen)."""
    cache = problem.__dict__.setdefault("_bench_declared", {})
    if info not in cache:
        cache[info] = len(getattr(problem, info)())
    return cache[info]


def _is_casadi(value: Any) -> bool:
    return type(value).__module__.startswith("casadi")


def _size(value: Any) -> int | None:
    if _is_casadi(value):
        return int(value.numel())
    size = getattr(value, "size", None)
    if callable(size):  # torch: size() is the shape
        return int(value.numel())
    return int(size) if isinstance(size, int) else None


# ---- older forms ------------------------------------------------------------------------------
def _positional(fn: Callable[..., Any]) -> int:
    """Number of positional parameters of a method, self excluded."""
    params = list(inspect.signature(fn).parameters.values())[1:]
    return sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params)


def _adapt_legacy_methods(cls: type) -> None:
    """Accept two forms plugins written before issue 14 use: ``dynamics(s, u, ops)`` (no y)
    and ``cost(t, s_final, y, ops)`` (now ``terminal_cost``)."""
    dynamics = cls.__dict__.get("dynamics")
    if callable(dynamics) and not getattr(dynamics, "__isabstractmethod__", False) \
            and _positional(dynamics) == 3:
        warnings.warn(f"{cls.__name__}.dynamics(s, u, ops) is the old form; write "
                      "dynamics(s, u, y, ops)", DeprecationWarning, stacklevel=4)

        def adapted(self: Any, s: Any, u: Any, y: Any, ops: Ops, _old: Any = dynamics) -> Any:
            return _old(self, s, u, ops)

        adapted.__doc__ = dynamics.__doc__
        cls.dynamics = adapted  # type: ignore[attr-defined]
    cost = cls.__dict__.get("cost")
    if callable(cost) and "terminal_cost" not in cls.__dict__:
        warnings.warn(f"{cls.__name__}.cost is the old name of terminal_cost",
                      DeprecationWarning, stacklevel=4)
        cls.terminal_cost = cost  # type: ignore[attr-defined]
