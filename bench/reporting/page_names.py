"""The names of ``bench report``'s pages: ``RUN-ID.html`` in the output folder, and never
over a page of another run.

A run id is checked to be one before it names a file (:func:`bench.reporting.run_rows.
check_run_id`), so a page lands inside the output folder. Two runs may carry one id (a
leaderboard config's ``leaderboard-tabletop``, made in two results folders): the first named
takes ``RUN-ID.html``, the others ``RUN-ID@2.html``, ``RUN-ID@3.html`` and so on; ``@`` is no
character of a run id, so such a name is never another run's ``RUN-ID.html``. A page records
which run it shows (:func:`run_mark`: its id and start time) in a ``<meta>`` tag, and a file
already in the folder is written over only by a page of that same run: any other file keeps
its name and the page takes the next free one. ``index`` is the index's name.
"""

from __future__ import annotations

import html
import re
from collections.abc import Sequence
from pathlib import Path

from bench.running.config import Manifest

INDEX = "index"
_MARK = re.compile(r'<meta name="trajbench-run" content="([^"]*)">')
# the title of a report page written before the mark (a run id has no space or comma)
_OLD_TITLE = re.compile(r"<title>trajbench report: [^<]*, run ([^<\s]+)</title>")
_HEAD_BYTES = 4096  # the tag is in a page's head, before its title


def run_mark(manifest: Manifest) -> str:
    """What tells a run from another run of the same id: the id and the start time."""
    return f"{manifest.run_id} {manifest.started}"


def mark_tag(manifest: Manifest) -> str:
    """The ``<meta>`` tag a page of the run carries in its head."""
    return f'<meta name="trajbench-run" content="{html.escape(run_mark(manifest))}">'


def _free_for(path: Path, mark: str) -> bool:
    """Whether the page of the run marked ``mark`` may be written to ``path``: nothing is
    there, or that run's own page."""
    if not path.exists():
        return True
    try:
        with path.open("rb") as file:
            head = file.read(_HEAD_BYTES).decode("utf-8", "replace")
    except OSError:  # a folder, or a file this process may not read: not ours
        return False
    found = _MARK.search(head)
    if found is None:  # a page from before pages carried their run's mark: its title's run id
        title = _OLD_TITLE.search(head)
        return title is not None and html.unescape(title.group(1)) == mark.split(" ", 1)[0]
    return html.unescape(found.group(1)) == mark


def page_stems(manifests: Sequence[Manifest], out_dir: Path) -> list[str]:
    """The page name (without ``.html``) of each run, in order: distinct, none of them
    ``index``, none over another run's page in ``out_dir``."""
    marks = [run_mark(m) for m in manifests]
    stems: list[str | None] = [None] * len(manifests)
    taken = {INDEX}
    for j, manifest in enumerate(manifests):  # first each id for the first run of it
        if manifest.run_id not in taken and _free_for(out_dir / f"{manifest.run_id}.html",
                                                      marks[j]):
            stems[j] = manifest.run_id
            taken.add(manifest.run_id)
    for j, manifest in enumerate(manifests):
        count = 2
        while stems[j] is None:
            stem = f"{manifest.run_id}@{count}"
            if stem not in taken and _free_for(out_dir / f"{stem}.html", marks[j]):
                stems[j] = stem
                taken.add(stem)
            count += 1
    return [stem for stem in stems if stem is not None]
