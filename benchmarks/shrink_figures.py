"""Re-encode the committed leaderboards' figures as today's code writes them, and say the sizes.

The rows that made the committed pages are not in the repository (``results/`` is ignored)
and making them again takes hours, so the pages cannot simply be regenerated when the way
figures are encoded changes. This script brings them to what ``bench leaderboard`` writes
now, image-encoding-wise, without the rows:

* every PNG embedded in ``ROOT/**/*.html`` and every ``ROOT/**/img/*.png`` goes through
  :func:`bench.reporting.png.compact_png` (the encoder every figure the reports, plots and
  leaderboards write goes through);
* an HTML page still over :data:`bench.reporting.report_html.PAGE_BUDGET` keeps as many of
  its per-instance figures as fit (:func:`bench.reporting.report_html.fit_instances`, as
  ``bench leaderboard`` does) and its note says so.

Tables, text and the markdown pages are not touched. Run from the repository root::

    python benchmarks/shrink_figures.py               # rewrite what changes, print sizes
    python benchmarks/shrink_figures.py --check       # exit 1 if anything would change
"""

from __future__ import annotations

import argparse
import base64
import html
import re
import sys
from pathlib import Path

from bench.io import write_atomic
from bench.reporting.png import compact_png
from bench.reporting.report_html import PAGE_BUDGET, fit_instances, image_tag

DATA_URI = re.compile(r"data:image/png;base64,([A-Za-z0-9+/=]+)")
SECTION = re.compile(r'<section id="instances">.*?</section>', re.S)
FIGURE = re.compile(r'<figure class="instance" data-instance="\d+"><img src="data:image/png;'
                    r'base64,([A-Za-z0-9+/=]+)" alt="[^"]*"><figcaption>(.*?)</figcaption>'
                    r"</figure>", re.S)
TOTAL = re.compile(r"of the run's (\d+) instances")
CUT = "as many as keep this page under"


def _reencode(match: re.Match[str]) -> str:
    png = compact_png(base64.b64decode(match[1]))
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def shrink_page(text: str) -> tuple[str, str]:
    """(the page with its figures re-encoded and its instances fitted, what was done)."""
    section = SECTION.search(text)
    if section is None or not FIGURE.search(section[0]):
        return DATA_URI.sub(_reencode, text), "no per-instance view"
    figures = [(html.unescape(caption), image_tag(compact_png(base64.b64decode(data)),
                                                  html.unescape(caption)))
               for data, caption in FIGURE.findall(section[0])]
    total = TOTAL.search(section[0])
    if total is None:
        raise SystemExit("a per-instance view without its note 'N of the run's M instances'")
    # render_page joins its parts with newlines: the section stands alone on its lines
    before = DATA_URI.sub(_reencode, text[:section.start()]).removesuffix("\n")
    after = DATA_URI.sub(_reencode, text[section.end():]).removeprefix("\n")
    page = fit_instances(before, figures, int(total[1]), after, PAGE_BUDGET,
                         cut=CUT in section[0])
    kept = len(FIGURE.findall(SECTION.search(page)[0]))
    return page, f"{kept} of {len(figures)} instance figures kept"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("root", nargs="?", default="leaderboards", type=Path,
                        help="folder of the pages (default leaderboards)")
    parser.add_argument("--check", action="store_true",
                        help="change nothing; exit 1 if a file would change or a page is over "
                        "the budget")
    args = parser.parse_args(argv)
    sizes = {f: f.stat().st_size for f in args.root.rglob("*") if f.is_file()}
    total_before = sum(sizes.values())
    changed, over = [], []
    for page in sorted(args.root.rglob("*.html")):
        old = page.read_text(encoding="utf-8")
        new, what = shrink_page(old)
        size = len(new.encode())
        print(f"{page}: {len(old.encode())} -> {size} bytes ({what})")
        if size >= PAGE_BUDGET:
            over.append(page)
        if new != old:
            changed.append(page)
            sizes[page] = size
            if not args.check:
                write_atomic(page, new.encode())
    for image in sorted(p for p in args.root.rglob("*.png") if p.parent.name == "img"):
        old_bytes = image.read_bytes()
        new_bytes = compact_png(old_bytes)
        if new_bytes != old_bytes:
            print(f"{image}: {len(old_bytes)} -> {len(new_bytes)} bytes")
            changed.append(image)
            sizes[image] = len(new_bytes)
            if not args.check:
                write_atomic(image, new_bytes)
    print(f"{args.root}: {total_before} -> {sum(sizes.values())} bytes in all; "
          f"{len(changed)} files {'would change' if args.check else 'changed'}")
    for page in over:
        print(f"{page} is over the {PAGE_BUDGET}-byte budget", file=sys.stderr)
    return 1 if over or (args.check and changed) else 0


if __name__ == "__main__":
    sys.exit(main())
