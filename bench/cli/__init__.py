"""The ``bench`` command line: one module per group of commands (:mod:`.plugins`,
:mod:`.solve`, :mod:`.data`, :mod:`.run`, :mod:`.train`, :mod:`.sample`, :mod:`.check`), rich
rendering apart (:mod:`.render`), command-line values made settings in :mod:`.arguments`, all
assembled by :mod:`.main`. The console script is ``bench.cli:main``.
"""

from __future__ import annotations

from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """``bench``'s entry point (:func:`bench.cli.main.main`), imported when called."""
    from bench.cli.main import main as run

    return run(argv)
