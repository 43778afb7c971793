"""The machinery of the conformance suite: checks, their results and a plugin's report.

A check is a plain function of a *subject* (the plugin under test and what it is tested on)
that returns nothing when the plugin conforms, raises ``AssertionError`` with a message
saying what is wrong when it does not, and raises :class:`Skip` when it does not apply. Any
other exception is the plugin failing in its own code: the check reports it as an error, with
the place it was raised, and the suite goes on with the next check.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

Kind = Literal["problem", "generator", "refiner"]
Outcome = Literal["passed", "failed", "error", "skipped"]


class Skip(Exception):  # noqa: N818 (pytest's word for it)
    """The check does not apply to this plugin; the message says why."""


@dataclass(frozen=True)
class Check:
    """One named check of the suite for plugins of ``kind``."""

    kind: Kind
    name: str
    doc: str
    fn: Callable[[Any], None]


@dataclass
class CheckResult:
    """What one check said of one plugin."""

    check: str
    outcome: Outcome
    message: str = ""
    seconds: float = 0.0
    doc: str = ""


@dataclass
class Report:
    """Every check's result for one plugin, as ``bench check`` prints it."""

    kind: Kind
    name: str
    tested_on: str
    results: list[CheckResult] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No check failed or raised (skipped ones do not count against a plugin)."""
        return all(r.outcome in ("passed", "skipped") for r in self.results)

    def counts(self) -> dict[str, int]:
        out = {outcome: 0 for outcome in ("passed", "failed", "error", "skipped")}
        for result in self.results:
            out[result.outcome] += 1
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "tested_on": self.tested_on,
                "ok": self.ok, "counts": self.counts(),
                "results": [asdict(r) for r in self.results]}


_CHECKS: dict[str, list[Check]] = {"problem": [], "generator": [], "refiner": []}


def check(kind: Kind) -> Callable[[Callable[[Any], None]], Callable[[Any], None]]:
    """Register ``fn`` as a check of ``kind``, named after the function (``check_`` dropped),
    described by its docstring's first paragraph."""
    def register(fn: Callable[[Any], None]) -> Callable[[Any], None]:
        paragraph = (fn.__doc__ or "").strip().split("\n\n")[0]
        _CHECKS[kind].append(Check(kind=kind, name=fn.__name__.removeprefix("check_"),
                                   doc=" ".join(paragraph.split()), fn=fn))
        return fn
    return register


def registered(kind: Kind) -> list[Check]:
    """The checks of ``kind`` registered so far, in the order they run (the modules that
    define them register on import; :func:`bench.conformance.suite.checks` imports them)."""
    return list(_CHECKS[kind])


def run_check(one: Check, subject: Any) -> CheckResult:
    """Run one check on ``subject``; never raises for what the plugin does."""
    start = time.perf_counter()
    try:
        one.fn(subject)
    except Skip as err:
        outcome, message = "skipped", str(err)
    except AssertionError as err:
        outcome, message = "failed", str(err) or "assertion failed"
    except Exception as err:  # the plugin's own code raised: report, go on
        outcome, message = "error", f"{type(err).__name__}: {err} ({_where(err)})"
    else:
        outcome, message = "passed", ""
    return CheckResult(check=one.name, outcome=outcome, message=message,
                       seconds=time.perf_counter() - start, doc=one.doc)


def run_all(checks: Iterable[Check], subject: Any,
            only: Iterable[str] | None = None) -> list[CheckResult]:
    """Each of ``checks`` (or those named in ``only``) on ``subject``, in order."""
    wanted = set(only) if only else None
    return [run_check(one, subject) for one in checks if wanted is None or one.name in wanted]


def _where(err: BaseException) -> str:
    """file:line of the innermost frame, where a plugin's bug most likely is."""
    frames = traceback.extract_tb(err.__traceback__)
    if not frames:
        return "no traceback"
    last = frames[-1]
    return f"raised at {last.filename}:{last.lineno} in {last.name}"
