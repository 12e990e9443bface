"""Figures drawn without pyplot and saved as PNG cropped to what they show, in one drawing.

pyplot adds a figure manager, a backend switch and a module that takes longer to import than the
figure itself; the Agg canvas alone is what a file needs. `bbox_inches="tight"` costs a whole second
layout pass (every tick, label and legend measured, then drawn again): about a third of a figure's
time. A PNG is cropped here from the drawing itself instead: the figure is drawn once on a canvas
widened to the right (legends hang out of the axes there), and the saved picture is the box of
every pixel that is not background, plus the same padding `savefig` leaves (`savefig.pad_inches`).
Everything keeps its place in inches, so the figure is the one `bbox_inches="tight"` gives, but for
the crop (ink, not text boxes: a few pixels tighter). Vector formats are saved by `savefig`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["new_figure", "save_cropped", "warm_up", "ROOM_IN", "PNG_COMPRESSION"]

ROOM_IN = 4.0
"""Width (in) added right of a figure for what hangs out of its axes (legends): more than the
longest legend the figures draw; a picture whose ink reaches the canvas' edge is saved by
`savefig(bbox_inches="tight")` instead, so nothing is ever cut off."""

PNG_COMPRESSION = 3
"""zlib level of the PNGs: half the time of level 6 (PIL's default) for files as large as the RGBA
ones `savefig` wrote (RGB at 3 against RGBA at 6, 0-15 % larger than RGB at 6)."""


def new_figure(figsize: tuple[float, float], dpi: float, nrows: int = 1, ncols: int = 1, **kw):
    """(figure, axes) as `pyplot.subplots` gives them, on an Agg canvas of its own at `dpi` (the
    saving dpi: layout and drawing then measure text once, at the size it is saved)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)


def _widen(fig, extra_in: float) -> None:
    """Add `extra_in` inches right of `fig`, every axes and figure text keeping its place in inches."""
    width, height = fig.get_size_inches()
    scale = width / (width + extra_in)
    boxes = [(ax, ax.get_position(original=True)) for ax in fig.axes]
    fig.set_size_inches(width + extra_in, height)
    for ax, box in boxes:
        ax.set_position([box.x0 * scale, box.y0, box.width * scale, box.height], which="original")
    for text in fig.texts:              # suptitle: centred over the figure as it was
        x, y = text.get_position()
        text.set_position((x * scale, y))


def save_cropped(fig, path: Path, pad_in: float | None = None) -> Path:
    """Write `fig` to the PNG `path` at its own dpi, cropped to its ink plus `pad_in` inches
    (default `savefig.pad_inches`). A figure that is not opaque, or one the rc settings ask to save
    on another background (`savefig.transparent`, `savefig.facecolor`), is saved by `savefig`."""
    from matplotlib import __version__, rcParams
    from matplotlib.colors import to_rgba
    from PIL import Image, PngImagePlugin

    pad_in = rcParams["savefig.pad_inches"] if pad_in is None else pad_in
    background = np.round(np.array(to_rgba(fig.get_facecolor())) * 255).astype(np.uint8)
    if background[3] != 255 or rcParams["savefig.transparent"] or rcParams["savefig.facecolor"] != "auto":
        # what savefig would paint behind the figure is not the canvas' opaque face: let it
        fig.savefig(path, dpi=fig.dpi, bbox_inches="tight", pad_inches=pad_in)
        return path
    _widen(fig, ROOM_IN)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    # a pixel as one uint32: a hundred times faster than comparing its four bytes apart
    ink = rgba.view(np.uint32)[..., 0] != background.view(np.uint32)[0]
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    height, width = ink.shape
    if not len(rows) or rows[0] == 0 or cols[0] == 0 or rows[-1] == height - 1 or cols[-1] == width - 1:
        fig.savefig(path, dpi=fig.dpi, bbox_inches="tight", pad_inches=pad_in)   # ink at an edge: cut off
        return path
    pad = int(round(pad_in * fig.dpi))
    # RGB: the figure is opaque, and the alpha byte would cost a quarter more to compress
    out = np.empty((rows[-1] - rows[0] + 1 + 2 * pad, cols[-1] - cols[0] + 1 + 2 * pad, 3), np.uint8)
    out[...] = background[:3]
    out[pad:len(out) - pad, pad:out.shape[1] - pad] = rgba[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1, :3]
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", f"Matplotlib version{__version__}, https://matplotlib.org/")
    Image.fromarray(out, "RGB").save(path, format="png", pnginfo=info, dpi=(fig.dpi, fig.dpi),
                                     compress_level=PNG_COMPRESSION)
    return path


def warm_up() -> None:
    """Import what drawing needs, once, before the copies that draw are forked (each would import
    it again)."""
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.figure  # noqa: F401
    import matplotlib.patches  # noqa: F401
    import PIL.PngImagePlugin  # noqa: F401

