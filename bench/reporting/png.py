"""Figures as small PNGs: every figure the plots, the reports and the leaderboards write or
embed goes through :func:`compact_png`, so what is committed stays small (a leaderboard's
HTML page under a megabyte) and a page made today encodes its figures as one made later.

A line plot on white loses nothing visible as a palette PNG of at most 256 colours (octree
quantisation: the anti-aliasing shades merge into fewer, longer runs than median cut
gives, for a file about half the size). A figure wider than :data:`MAX_WIDTH` pixels is
scaled down to it first: that is the widest a report page shows a figure (its body is at
most 1500 px wide), so a reader of the page sees the same pixels.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from bench.io import write_atomic

DPI = 120  # matplotlib's resolution for every figure trajbench draws
MAX_WIDTH = 1500  # pixels: the report page's widest (its body's max-width)
COLOURS = 256


_PASSES = 6  # octree passes at most: a second or third one is a fixed point in practice


def compact_png(data: bytes) -> bytes:
    """``data`` (any image Pillow reads) as a palette PNG of at most :data:`COLOURS` colours
    and :data:`MAX_WIDTH` pixels wide, compressed with ``optimize``.

    Octree quantisation is repeated until it changes nothing (twice or three times: a pass
    can merge the shades the one before left), so encoding is idempotent: what this returns
    comes back byte for byte when encoded again, and a figure is never worn down by being
    copied or embedded."""
    from PIL import Image, ImageChops

    with Image.open(io.BytesIO(data)) as image:
        image.load()
        # a PNG already of this form: a palette without transparency, narrow enough
        fits = (image.format == "PNG" and image.mode == "P" and image.width <= MAX_WIDTH
                and "transparency" not in image.info)
        rgb = _on_white(image)
    if rgb.width > MAX_WIDTH:
        height = max(1, round(rgb.height * MAX_WIDTH / rgb.width))
        rgb = rgb.resize((MAX_WIDTH, height), Image.Resampling.LANCZOS)
    for passes in range(_PASSES):
        quantised = rgb.quantize(colors=COLOURS, method=Image.Quantize.FASTOCTREE)
        back = quantised.convert("RGB")
        if ImageChops.difference(back, rgb).getbbox() is None:  # a fixed point
            if passes == 0 and fits:
                return data  # already what this writes: the same bytes
            break
        rgb = back
    buffer = io.BytesIO()
    quantised.save(buffer, "PNG", optimize=True)
    return buffer.getvalue()


def _on_white(image: Any) -> Any:
    """The image as RGB, anything transparent laid on white (as a page shows it)."""
    from PIL import Image

    if image.mode in ("RGBA", "LA", "PA") or (image.mode == "P" and
                                              "transparency" in image.info):
        rgba = image.convert("RGBA")
        white = Image.new("RGB", rgba.size, "white")
        white.paste(rgba, mask=rgba.getchannel("A"))
        return white
    return image.convert("RGB")


def figure_png(fig: Any) -> bytes:
    """A matplotlib figure as compact PNG bytes (:data:`DPI`, tight); the figure is closed.
    One wider than :data:`MAX_WIDTH` at :data:`DPI` is drawn again at the resolution that
    fits it (crisper and smaller than the wide one scaled down)."""
    import matplotlib.pyplot as plt

    try:
        png = _savefig(fig, DPI)
        width = _width(png)
        if width > MAX_WIDTH:  # bbox_inches="tight" pads in inches: its width scales with dpi
            png = _savefig(fig, DPI * (MAX_WIDTH - 2) / width)
    finally:
        plt.close(fig)
    return compact_png(png)


def _savefig(fig: Any, dpi: float) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
    return buffer.getvalue()


def _width(png: bytes) -> int:
    """The width of PNG bytes, from their IHDR chunk."""
    return int.from_bytes(png[16:20], "big")


def save_figure(fig: Any, path: Path) -> Path:
    """A matplotlib figure to ``path`` as a compact PNG, atomically; the figure is closed.
    Returns ``path``."""
    path = Path(path)
    write_atomic(path, figure_png(fig))
    return path


def compact_file(path: Path) -> bytes:
    """The PNG in ``path`` as :func:`compact_png` encodes it (a plugin's figure, written by
    its own code, is made as small as the rest before it is copied or embedded)."""
    return compact_png(Path(path).read_bytes())
