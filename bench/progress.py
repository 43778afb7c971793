"""The one progress-bar layout every long command uses (rich): label, bar, done/total, an
optional live field, elapsed time and ETA."""

from __future__ import annotations

from typing import Any


def progress_bar(console: Any, label: str, field: str | None = None) -> Any:
    """A rich Progress; ``label`` may be "{task.description}", ``field`` a task field name."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = [TextColumn(label), BarColumn(), MofNCompleteColumn()]
    if field:
        columns.append(TextColumn(f"{{task.fields[{field}]}}"))
    columns += [TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn()]
    return Progress(*columns, console=console, transient=False)
