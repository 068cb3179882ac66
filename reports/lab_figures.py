"""Laboratory overlays of the report (seed section 4.1, Figs 3-5 against Figs 6, 8 and 9): DEM curves in
grey against the laboratory tests read from CSV (``labdata.py``), each with its origin in the legend."""

from __future__ import annotations

import numpy as np

from .figure_kit import WINDOW_NOTE, NotRun
from .figure_kit import bond_color as _color
from .figure_kit import legend as _legend
from .figure_kit import new_figure as _new
from .records import Ensemble, Test


def _lab(lab):
    if not lab:
        raise NotRun("no laboratory CSV given (--lab)")
    return lab


def _lab_label(t: Test) -> str:
    return f"lab {t.origin}" + (" [SYNTHETIC]" if t.synthetic else "")


def _lab_color(lab, t: Test) -> str:
    return _color([u.origin for u in lab], t.origin)


def lab_compression(dem, lab):
    """Seed Fig 3 against Fig 6: normalised void ratio e/e0 against p for DEM and laboratory tests."""
    lab = _lab(lab)
    fig, ax = _new(size=(6.8, 4.6))
    ax = ax[0, 0]
    for t in (t for t in dem if t.figures and t.figures & {"6a", "6b"} and t.path == "isotropic"):
        s = t.compression_states()
        e0 = t.rec["e"][0]
        ax.plot(s["p"], s["e"] / e0, "-", color="grey", lw=0.8, marker="o", ms=2, label="DEM compression (states)")
        if t.wets:
            sa = t.compression_states(after_wet=True)
            c = t.mean_collapse()
            ax.plot([c["p"], c["p"]], [c["e_before"] / e0, c["e_after"] / e0], color="grey", lw=2)
            ax.plot(sa["p"], sa["e"] / e0, ":", color="grey")
    for t in (t for t in lab if t.path == "isotropic"):
        e0 = t.rec["e"][0]
        ax.plot(t.rec["p"], t.rec["e"] / e0, "-o", ms=2, lw=1, color=_lab_color(lab, t), label=_lab_label(t))
    ax.set_xscale("log")
    ax.set_xlabel("mean (net) stress p [kPa] (log scale)")
    ax.set_ylabel("normalised void ratio e / e0 [1]")
    ax.set_title("Compression and wetting: DEM (grey) against laboratory data")
    _legend(ax)
    return fig


def lab_collapse(dem, lab):
    """Seed Fig 3 against Fig 6b: collapse de/e0 against the mean stress wetted at."""
    lab = _lab(lab)
    fig, ax = _new()
    ax = ax[0, 0]
    for group, style in ((dem, dict(marker="s", ms=5)), (lab, dict(marker="o", ms=9, mfc="none"))):
        pts: dict[tuple, list] = {}
        for t in (t for t in group if t.path == "isotropic" and t.wets and (t.figures is None or "6b" in t.figures)):
            c = t.mean_collapse() if isinstance(t, Ensemble) else t.collapse()
            key = (f"DEM, {t.label}" if t.origin == "DEM" else f"{_lab_label(t)}, {t.label}", t.initial_bond)
            pts.setdefault(key, []).append((c["p"], c["de"] / t.rec["e"][0]))
        bonds = [k[1] for k in pts]
        for (lbl, b), xy in pts.items():
            x, y = np.array(sorted(xy)).T
            ax.plot(x, y, "-", lw=0.8, color=_color(bonds, b), label=lbl, **style)
    ax.set_xscale("log")
    ax.set_xlabel("mean (net) stress at wetting p [kPa] (log scale)")
    ax.set_ylabel("collapse de / e0 [1]")
    ax.set_title("Collapse against mean stress: DEM (squares), laboratory (circles)")
    _legend(ax)
    return fig


def lab_shear(dem, lab):
    """Seed Figs 4-5 against Figs 8-9: q/p against axial strain from the start of shear."""
    lab = _lab(lab)
    fig, ax = _new(size=(6.8, 4.6))
    ax = ax[0, 0]
    for t in (t for t in dem if t.figures and t.figures & {"8", "9"} and t.shears and t.path == "constant_p"):
        c = t.shear_states()
        ax.plot(c["eps1"], c["q"] / c["p"], color="grey", lw=0.8, label=f"DEM, constant p ({WINDOW_NOTE})")
    for t in (t for t in lab if t.shears):
        c = t.shear_curve()
        ax.plot(c["eps1"], c["q"] / c["p"], "-o", ms=2, lw=1, color=_lab_color(lab, t), label=_lab_label(t))
    ax.set_xlabel("axial strain eps1 from start of shear [1]")
    ax.set_ylabel("stress ratio q/p [1] (each source's own p, q)")
    ax.set_title("Shear: DEM (grey) against laboratory data")
    _legend(ax)
    return fig
