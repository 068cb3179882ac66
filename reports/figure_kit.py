"""What the report's figure builders share: the ``NotRun`` refusal, one colour per bond value, the legend
and a new figure (``matplotlib.figure.Figure``, no pyplot state)."""

from __future__ import annotations

from matplotlib.figure import Figure

from .records import SHEAR_WINDOW

WINDOW_NOTE = f"records averaged over eps1 windows of {SHEAR_WINDOW:g}"


class NotRun(Exception):
    """A figure whose inputs are absent."""


def bond_color(bonds, b):
    """One colour per initial bond value."""
    cycle = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22"]
    return cycle[sorted(set(bonds)).index(b) % len(cycle)]


def legend(ax, **kw):
    h, labels = ax.get_legend_handles_labels()
    if h:
        uniq = dict(zip(labels, h, strict=True))
        ax.legend(uniq.values(), uniq.keys(), fontsize=7, **kw)


def new_figure(nrows=1, ncols=1, size=(6.4, 4.4), **kw):
    fig = Figure(figsize=size, layout="constrained")
    return fig, fig.subplots(nrows, ncols, squeeze=False, **kw)
