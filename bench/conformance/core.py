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
    needs: tuple[str, ...] = ()  # checks whose failure leaves this one nothing to test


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


def check(kind: Kind, needs: Iterable[str] = ()
          ) -> Callable[[Callable[[Any], None]], Callable[[Any], None]]:
    """Register ``fn`` as a check of ``kind``, named after the function (``check_`` dropped),
    described by its docstring's first paragraph. ``needs``: the checks it builds on (a
    check is not run, and says so, when one of them failed)."""
    def register(fn: Callable[[Any], None]) -> Callable[[Any], None]:
        paragraph = (fn.__doc__ or "").strip().split("\n\n")[0]
        _CHECKS[kind].append(Check(kind=kind, name=fn.__name__.removeprefix("check_"),
                                   doc=" ".join(paragraph.split()), fn=fn,
                                   needs=tuple(needs)))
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
        outcome, message = "error", _error_message(err)
    else:
        outcome, message = "passed", ""
    return CheckResult(check=one.name, outcome=outcome, message=message,
                       seconds=time.perf_counter() - start, doc=one.doc)


def run_all(checks: Iterable[Check], subject: Any,
            only: Iterable[str] | None = None) -> list[CheckResult]:
    """Each of ``checks`` (or those named in ``only``) on ``subject``, in order, without a
    cascade: a check whose ``needs`` failed is skipped because of it, and a check that fails
    with the very error an earlier check reported is reported as skipped because of that one
    (one mistake in a plugin is one failure, not ten)."""
    wanted = set(only) if only else None
    results: list[CheckResult] = []
    failed: dict[str, str] = {}     # a check that failed, or was skipped because of one -> root
    errors: dict[str, str] = {}     # a failure's message -> the check that reported it first
    for one in checks:
        if wanted is not None and one.name not in wanted:
            continue
        blocked = [name for name in one.needs if name in failed]
        if blocked:
            root = failed[blocked[0]]
            results.append(CheckResult(check=one.name, outcome="skipped", doc=one.doc,
                                       message=f"not run: check '{root}' failed"))
            failed[one.name] = root
            continue
        result = run_check(one, subject)
        if result.outcome in ("failed", "error"):
            key = _cause(result.message)
            if key in errors:
                root = errors[key]
                result = CheckResult(check=one.name, outcome="skipped", doc=one.doc,
                                     seconds=result.seconds,
                                     message=f"stopped by the error check '{root}' reported")
            else:
                errors[key], root = one.name, one.name
            failed[one.name] = root
        results.append(result)
    return results


def _cause(message: str) -> str:
    """A failure's message without the place it was raised (the same error reached through
    two checks is raised at the same place, but the text is what says it is the same)."""
    return message.split(" (raised at ")[0]


def _error_message(err: BaseException) -> str:
    """An exception a check met, as one message: the error and where it was raised. A
    trajbench error that names the plugin (a result checked where the plugin returned it)
    says what is wrong in the plugin's words; the place is then the plugin's own frame."""
    from bench.errors import BenchError

    if not isinstance(err, BenchError):
        return f"{type(err).__name__}: {err} ({_where(err)})"
    return f"{err} ({_where(err.__cause__)})" if err.__cause__ else str(err)


def _where(err: BaseException) -> str:
    """file:line of the innermost frame, where a plugin's bug most likely is."""
    frames = traceback.extract_tb(err.__traceback__)
    if not frames:
        return "no traceback"
    last = frames[-1]
    return f"raised at {last.filename}:{last.lineno} in {last.name}"
