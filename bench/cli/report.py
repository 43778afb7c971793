"""``bench report``: a finished run as a static HTML page to click through in a browser."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from bench.cli.arguments import count_or_zero
from bench.errors import ConfigError


def register(sub: Any) -> None:
    p = sub.add_parser("report", help="static HTML pages of finished runs (tables, profiles, "
                                      "per-instance view)")
    p.add_argument("run", nargs="+", help="run folders, e.g. results/20261213-101500-PROBLEM")
    p.add_argument("--out", default="reports",
                   help="folder for the pages: one RUN-ID.html per run (RUN-ID@2.html for a "
                        "second run of one id), the figures drawn in plots/ (default reports)")
    p.add_argument("--instances", type=count_or_zero, default=10, metavar="N",
                   help="instances drawn for the per-instance view (default 10; 0: all)")
    p.add_argument("--replot", action="store_true",
                   help="draw the run's figures afresh instead of reusing its plots/ folder")
    p.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    from bench.io import check_new_folder
    from bench.reporting.report_html import write_reports

    if args.instances < 0:
        raise ConfigError(f"--instances must be 0 (all) or more, got {args.instances}")
    check_new_folder(Path(args.out), "--out")
    command = "bench " + " ".join(sys.argv[1:]) if sys.argv[1:] else "bench report"
    named: dict[Path, Path] = {}
    for run in args.run:  # a run named twice (or by two paths) is reported once
        named.setdefault(Path(run).resolve(), Path(run))
    runs = list(named.values())
    for file in write_reports(runs, Path(args.out),
                              instance_count=args.instances or None, replot=args.replot,
                              command=command):
        print(file)
    return 0
