"""The ``bench`` command line.

Errors a user can cause (an unknown name, invalid settings, a bad file, a plugin that fails)
print one line on stderr and exit with code 2; anything else is our bug and stays a
traceback. ``BENCH_TRACEBACK=1`` prints the traceback behind a one-line error as well (a
plugin's own exception, for its author).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import traceback
from collections.abc import Sequence
from typing import Any, NoReturn

from bench.cli import check, data, plugins, report, run, sample, solve, train
from bench.errors import BenchError

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report Ctrl-C
# 128 + SIGPIPE: what a shell reports for `cat` stopped by a closed pipe, so `set -o pipefail`
# still sees that the output was cut short, while nothing is printed
EXIT_BROKEN_PIPE = 141


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (no usage dump) with exit code 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(EXIT_USER_ERROR)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="bench", description="trajbench: which warm start, which solver? "
                     "A benchmark of learned warm starts and NLP solvers for trajectory "
                     "optimisation (docs: docs/index.md)")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    plugins.register(sub)  # list, describe, describe-refiner
    solve.register(sub)
    data.register(sub)
    run.register_run(sub)
    train.register(sub)
    sample.register(sub)
    run.register_reports(sub)  # plot, leaderboard
    report.register(sub)
    check.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command. Output to a pipe that closes early (``bench list --json | head``) ends
    it quietly with EXIT_BROKEN_PIPE; whatever the command had written to disk stays."""
    try:
        try:
            return _main(argv)
        finally:  # in the try: a pipe that closed after the last write is found here
            sys.stdout.flush()
    except BrokenPipeError:
        # Python's advice for SIGPIPE: point stdout at devnull, so that the flush at exit
        # finds nothing to write and prints no "Exception ignored" line
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    # a command that takes its plugin's own options (bench sample) gets what argparse did not
    # know; every other command refuses it as argparse would
    args, extra = parser.parse_known_args(argv)
    if extra and not getattr(args, "plugin_options", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.extra = extra
    if args.version:
        from bench import __version__

        print(f"trajbench {__version__}")
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    previous = _terminate_as_interrupt()
    try:
        return args.func(args)
    except BenchError as err:
        if os.environ.get("BENCH_TRACEBACK"):
            traceback.print_exception(err)
        sys.stderr.write(f"bench: error: {_one_line(str(err))}\n")
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        hint = getattr(args, "resume_hint", None)
        sys.stderr.write("bench: interrupted" + (f"; finished work is kept (written atomically): "
                                                 f"{hint}" if hint else "") + "\n")
        return EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _one_line(message: str) -> str:
    """A message as one line (a plugin's exception text may hold several)."""
    return " ".join(part.strip() for part in message.splitlines() if part.strip())


def _terminate_as_interrupt() -> Any:
    """SIGTERM (``kill``, a batch system's time limit) ends a command the way Ctrl-C does:
    workers stopped, finished work kept, one line. Returns the previous handler."""
    def _raise(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGTERM, _raise)
    except ValueError:  # not the main thread (main() called from a thread): leave it
        return None


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
