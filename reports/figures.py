"""The seed paper's figures 6-13, regenerated from result files, plus specimen pictures and the lab overlays
(``lab_figures``).

Each builder takes the DEM tests and the lab tests and returns a matplotlib ``Figure``, or raises
:class:`NotRun` naming the inputs it lacked (the report lists it as "not run"). Tests are chosen by
their ``figures`` attr (``docs/results.md``); within them, by stage, path and wetting state.
Figures are built on ``matplotlib.figure.Figure`` (no pyplot state, no display needed).

What is drawn (docs/reports.md, "Curves"): points are states (``records.py``): compression curves
through the settled state closing each stage (markers), the records between them thin; shear curves
through the records averaged over axial strain windows of ``SHEAR_WINDOW``; wetting segments a
thick, light stroke of the test's colour under the curve they interrupt. The replicates of a test
(``replicate_of`` attr) are drawn as their mean with a min-max band; a run without replicates
draws each test.
"""

from __future__ import annotations

import numpy as np
from matplotlib import rc_context
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from dem_lab.boundary import of_file
from dem_lab.picture import draw_specimen as draw
from dem_lab.picture import drawn_contacts

from .figure_kit import WINDOW_NOTE, NotRun
from .figure_kit import bond_color as _color
from .figure_kit import legend as _legend
from .figure_kit import new_figure as _new
from .lab_figures import lab_collapse, lab_compression, lab_shear
from .records import SHEAR_WINDOW, Ensemble, Test, ensembles

PATHS = {"constant_p": "constant p", "constant_sigma3": "constant sigma3"}
STATE = {"marker": "o", "ms": 3.5, "lw": 1.2, "zorder": 3}     # a curve through states
PATH_STYLE = {"lw": 0.5, "alpha": 0.4, "zorder": 2}            # the records between states
WET_STYLE = {"lw": 7, "alpha": 0.3, "solid_capstyle": "round", "zorder": 1.5}   # under the curves
BAND = {"alpha": 0.2, "lw": 0, "zorder": 1}
BAND_LABEL = "shaded: min-max over the replicates"


def _feeding(tests, fig: str, need=lambda t: True) -> list[Ensemble]:
    out = [t for t in tests if t.figures is not None and fig in t.figures and need(t)]
    if not out:
        raise NotRun(f"no result file lists '{fig}' in its figures attr with the records this figure needs")
    return sorted(out, key=lambda t: (t.initial_bond, t.wet_p or 0, t.wet_stress_ratio or 0, t.test_id))


def _ep(ax):
    """e - ln p axes (seed Fig 6)."""
    ax.set_xscale("log")
    ax.set_xlabel("mean stress p [kPa] (log scale)")
    ax.set_ylabel("void ratio e [1]")


def _band(ax, t: Ensemble, x, s: dict, name: str, col):
    """The min-max band of ``name`` over the replicates of ``t`` (nothing for a single test)."""
    if t.k > 1:
        ax.fill_between(x, s[name + "_lo"], s[name + "_hi"], color=col, gid=f"band:{t.base_id}", **BAND)
        ax.fill_between([], [], [], color="grey", label=BAND_LABEL, **BAND)


def _wet_key(ax, col="grey", label="wetting (P_s released): thick light stroke"):
    ax.add_line(Line2D([], [], color=col, label=label, **WET_STYLE))


def _compression(ax, t: Ensemble, col, label, after_wet=False, ls="-"):
    """Settled states (markers) of ``t``'s compression, the records between them thin (single tests)."""
    if t.k == 1:
        ax.plot(*t.compression_curve(after_wet), ls, color=col, gid=f"path:{t.base_id}", **PATH_STYLE)
    s = t.compression_states(after_wet)
    _band(ax, t, s["p"], s, "e", col)
    ax.plot(s["p"], s["e"], ls, color=col, label=label, gid=f"states:{t.base_id}", **STATE)


# -- Fig 6 ------------------------------------------------------------------------------------------

def fig6a(dem, lab):
    """Seed Fig 6a: e - ln p compression curves, one per initial P_s (isotropic, no wetting)."""
    ts = _feeding(dem, "6a", lambda t: t.path == "isotropic" and t.compression_curve(settled=True)[0].size >= 2)
    fig, ax = _new()
    ax = ax[0, 0]
    bonds = [t.initial_bond for t in ts]
    for t in ts:
        _compression(ax, t, _color(bonds, t.initial_bond), t.label)
    _ep(ax)
    ax.set_title("Fig. 6a: isotropic compression for each initial P_s\n"
                 "markers: settled state at the end of each stage; thin: records between", fontsize=10)
    _legend(ax)
    return fig


def _saturated(dem, figs=("6a", "6b")):
    return [t for t in dem if t.figures is not None and t.figures & set(figs) and t.path == "isotropic"
            and not t.wets and t.initial_bond == 0]


def fig6b(dem, lab):
    """Seed Fig 6b: compression, wetting at constant p drawn as vertical drops, and the curve
    compressed after wetting at low stress (BCDE); the P_s = 0 curve for reference."""
    ts = _feeding(dem, "6b", lambda t: t.path == "isotropic" and t.wets)
    fig, ax = _new(size=(6.8, 4.8))
    ax = ax[0, 0]
    sat = _saturated(dem)
    held = sorted((s for s in sat if "6b" in s.figures and s.compression_states()["p"].size == 1),
                  key=lambda s: s.compression_states()["p"][0])
    if len(held) >= 2:   # the constant-rate saturated curve: one ramp-and-hold test per stress, its held states
        st = [s.compression_states() for s in held]
        ax.plot([x["p"][0] for x in st], [x["e"][0] for x in st], "k--", lw=1, marker="o", ms=2.5, zorder=3,
                label="P_s = 0 N (saturated: loaded at constant rate, held at p)")
    for s in ([] if len(held) >= 2 else sat[:1]):
        st = s.compression_states()
        _band(ax, s, st["p"], st, "e", "k")
        ax.plot(st["p"], st["e"], "k--", lw=1, marker="o", ms=2.5, zorder=3, label="P_s = 0 N (saturated, Fig. 6a)")
    bonds = [t.initial_bond for t in ts]
    for t in ts:
        col = _color(bonds, t.initial_bond)
        _compression(ax, t, col, t.label)
        c = t.mean_collapse(len(t.episodes()) - 1)
        a = t.mean_collapse(0)
        ax.plot([a["p"], c["p"]], [a["e_before"], c["e_after"]], color=col, gid=f"wet:{t.base_id}", **WET_STYLE)
        ax.plot([c["p"]], [c["e_after"]], "v", color=col, ms=5, zorder=3)
        if t.compression_curve(after_wet=True, settled=True)[0].size >= 2:
            _compression(ax, t, col, f"compressed after wetting at {a['p']:g} kPa", after_wet=True, ls=":")
    _wet_key(ax, label="wetting at constant p (thick light stroke, test colour; v: after)")
    _ep(ax)
    ax.set_title("Fig. 6b: collapse on wetting at constant mean stress")
    _legend(ax)
    return fig


def fig7(dem, lab):
    """Seed Fig 7: change of e against P_s released, one curve per mean stress (initial P_s = 20 N);
    points are the settled states of the wetting increments."""
    ts = _feeding(dem, "7", lambda t: t.path == "isotropic" and t.wets)
    fig, ax = _new()
    ax = ax[0, 0]
    ps = [t.collapse()["p"] for t in ts]
    for t in ts:
        col = _color(ps, t.collapse()["p"])
        s = t.wetting_states()
        _band(ax, t, s["released"], s, "de", col)
        ax.plot(s["released"], s["de"], "-o", ms=3, color=col, gid=f"states:{t.base_id}",
                label=f"p = {t.mean_collapse()['p']:.3g} kPa ({t.label})")
    ax.set_xlabel("adhesive force released, P_s(start) - P_s [N]")
    ax.set_ylabel("decrease of void ratio, e(start) - e [1]")
    ax.set_title("Fig. 7: collapse progress as P_s is released\n(settled state of each wetting increment)",
                 fontsize=10)
    _legend(ax)
    return fig


# -- Figs 8-10 --------------------------------------------------------------------------------------

def _shear_axes(ax_r, ax_v, t: Ensemble, col, label, strains=("epsv",), ls="-"):
    """Stress ratio and strains against eps1 from the start of shear, through the averaged states;
    wetting states under a thick light stroke of the test's colour."""
    s = t.shear_states(SHEAR_WINDOW)
    x = s["eps1"]
    _band(ax_r, t, x, s, "stress_ratio", col)
    ax_r.plot(x, s["stress_ratio"], ls, color=col, lw=1.2, zorder=3, label=label, gid=f"states:{t.base_id}")
    for n, (k, style) in enumerate(zip(strains, ("-", "--"), strict=False)):
        _band(ax_v, t, x, s, k, col)
        ax_v.plot(x, s[k], style if ls == "-" else ls, color=col, lw=1.2, zorder=3, label=label if n == 0 else None)
    wet = np.flatnonzero(s["wetting"])
    for i in wet[wet > 0]:
        seg = [i - 1, i]
        ax_r.plot(x[seg], s["stress_ratio"][seg], color=col, gid=f"wet:{t.base_id}", **WET_STYLE)
        for k in strains:
            ax_v.plot(x[seg], s[k][seg], color=col, **WET_STYLE)
    if wet.size:
        _wet_key(ax_r)


def _key(t: Test) -> tuple:
    """Colour key of a shear test, the same on both stress paths: bond and the ratio wetted at."""
    return (t.initial_bond, round(t.collapse()["ratio"], 3) if t.wets else 0.0)


def _shear_grid(ts, title, refs=(), strains=("epsv",), ylabel="volumetric strain epsv [1]"):
    paths = [p for p in PATHS if any(t.path == p for t in ts)] or list(PATHS)
    fig, ax = _new(2, len(paths), size=(4.2 * len(paths) + 1, 6.2), sharex="col")
    for j, path in enumerate(paths):
        for r in (r for r in refs if r.path == path):
            _shear_axes(ax[0, j], ax[1, j], r, "grey", f"{r.label}, no wetting", strains, ls=":")
        for t in (t for t in ts if t.path == path):
            extra = f", wetted at R = {t.collapse()['ratio']:.2f}" if t.wets else ""
            _shear_axes(ax[0, j], ax[1, j], t, _color([_key(u) for u in ts], _key(t)), t.label + extra, strains)
        ax[0, j].set_title(f"({'ab'[j]}) {PATHS[path]}")
        ax[0, j].set_ylabel("stress ratio sigma1/sigma3 [1]")
        ax[1, j].set_ylabel(ylabel)
        ax[1, j].set_xlabel("axial strain eps1 from start of shear [1]")
        _legend(ax[0, j])
    fig.suptitle(f"{title}\n({WINDOW_NOTE}; stress-controlled stages end at their settled state)", fontsize=10)
    return fig


def fig8(dem, lab):
    """Seed Fig 8: stress ratio and epsv against eps1, P_s = 0 and 5 N, constant p and constant sigma3."""
    ts = _feeding(dem, "8", lambda t: t.shears and not t.wets)
    return _shear_grid(ts, "Fig. 8: shear with and without adhesive force")


def fig9(dem, lab):
    """Seed Fig 9: collapse at different stress ratios; the P_s = 0 test of Fig. 8 dotted for reference."""
    ts = _feeding(dem, "9", lambda t: t.shears and t.wets)
    refs = [t for t in dem if t.figures and t.figures & {"8", "9"} and t.shears and not t.wets
            and t.initial_bond == 0]
    return _shear_grid(ts, "Fig. 9: wetting during shear at different stress ratios", refs,
                       strains=("epsv", "eps3"), ylabel="strain epsv (solid), eps3 (dashed) [1]")


def fig10(dem, lab):
    """Seed Fig 10: wetting during shear from different initial P_s (epsv collapse)."""
    ts = _feeding(dem, "10", lambda t: t.shears and t.wets)
    return _shear_grid(ts, "Fig. 10: wetting during shear from different initial P_s")


# -- Figs 11-13: polar histograms -------------------------------------------------------------------

def _polar(ax, ds, i, var, label, color, fill=True):
    """Plot ``var`` (record, angle) at record ``i`` mirrored to 360 degrees (normals are undirected)."""
    _polar_values(ax, ds, ds[var].values[i], label, color, fill)


def _polar_values(ax, ds, v, label, color, fill=True):
    """Rose histogram outline: each bin an arc at its value, bins mirrored to [180, 360)."""
    c = np.asarray(ds["angle"].values, float)
    w = 180.0 / c.size
    c, v = np.r_[c, c + 180], np.tile(np.asarray(v, float), 2)
    th = np.radians(np.c_[c - w / 2, c + w / 2].ravel())
    th, v = np.r_[th, th[:1]], np.r_[np.repeat(v, 2), v[:1]]
    ax.plot(th, v, color=color, lw=1.5, label=label)
    if fill:
        ax.fill(th, np.nan_to_num(v), color=color, alpha=0.15)


def _has_fabric(t: Test) -> bool:
    return t.ds is not None and "contact_normals" in t.ds and "rho_by_angle" in t.ds


def _before_after(t: Test, title: str):
    c = t.collapse()
    fig, ax = _new(1, 2, size=(9, 4.6), subplot_kw={"projection": "polar"})
    for j, (var, name) in enumerate((("contact_normals", "(a) contact normals M(theta) [contacts per bin]"),
                                     ("rho_by_angle", "(b) stability index rho(theta) [1]"))):
        _polar(ax[0, j], t.ds, c["start"], var, "before collapse", "tab:blue")
        _polar(ax[0, j], t.ds, c["end"], var, "after collapse", "crimson")
        ax[0, j].set_title(name + "\ntheta [deg]", fontsize=9)
        ax[0, j].legend(fontsize=7, loc="lower left", bbox_to_anchor=(-0.1, -0.12))
    fig.suptitle(f"{title}\n{t.test_id}: {t.label} released at p = {c['p']:.3g} kPa, "
                 f"stress ratio {c['ratio']:.3g}", fontsize=10)
    return fig


def fig11(dem, lab):
    """Seed Fig 11: contact normals and rho before/after collapse at constant p (F -> D of Fig 6b)."""
    t = _feeding(dem, "11", lambda t: t.wets and _has_fabric(t))[-1]
    return _before_after(t, "Fig. 11: fabric on collapse during isotropic compression")


def fig12(dem, lab):
    """Seed Fig 12: contact normals and rho before/after collapse at constant stress ratio (A -> B of Fig 9a)."""
    t = _feeding(dem, "12", lambda t: t.wets and t.shears and _has_fabric(t))[0]
    return _before_after(t, "Fig. 12: fabric on collapse during shear")


def fig13(dem, lab):
    """Seed Fig 13: contact normals after collapse during shear (B) against the un-wetted specimen with
    the same initial P_s at the same axial strain (B')."""
    wet = _feeding(dem, "13", lambda t: t.wets and t.shears and _has_fabric(t))[0]
    ref = [t for t in _feeding(dem, "13", lambda t: not t.wets and t.shears and _has_fabric(t))
           if t.path == wet.path and t.initial_bond == wet.initial_bond]
    if not ref:
        raise NotRun("no un-wetted shear test with the same path and P_s lists '13' in its figures attr")
    ref = ref[0]
    c = wet.collapse()
    cur = wet.shear_curve()
    eb = float(cur["eps1"][cur["index"] == c["end"]][0])
    fb = ref.fabric_at_shear_strain(eb)
    if fb is None:
        raise NotRun(f"the un-wetted test {ref.test_id} does not reach eps1 = {eb:.3g}")
    fig, ax = _new(size=(5.4, 5.4), subplot_kw={"projection": "polar"})
    ax = ax[0, 0]
    m = "contact_normals"
    _polar(ax, wet.ds, c["start"], m, "A: before collapse", "tab:blue", fill=False)
    _polar(ax, wet.ds, c["end"], m, f"B: after collapse ({wet.test_id})", "crimson")
    _polar_values(ax, wet.ds, fb["M"], f"B': un-wetted {ref.label} ({ref.test_id})", "black", fill=False)
    ax.set_title("Fig. 13: contact normals M(theta) [contacts per bin], theta [deg]\n"
                 f"at eps1 = {eb:.4g} from start of shear (B' interpolated between records)", fontsize=9)
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(-0.15, -0.15))
    return fig


# -- specimen pictures ------------------------------------------------------------------------------

def _snapshot(ds, record: int, prefer: str) -> int:
    rec = np.asarray(ds["snapshot_record"].values, int)
    lab = np.asarray(ds["snapshot_label"].values).astype(str)
    cost = np.abs(rec - record) + 0.5 * (lab != prefer)
    return int(np.argmin(cost))


def _contacts(ds, k: int):
    """Contacts of snapshot ``k`` that carry a normal force: (i, j, f_n [N])."""
    return drawn_contacts(ds["snap_contact_i"].values[k], ds["snap_contact_j"].values[k],
                          ds["snap_contact_fn"].values[k])


def max_contact_force(ds, snapshots) -> float:
    """Largest normal force [N] over the given snapshots: the common force scale of their pictures."""
    return max([float(_contacts(ds, k)[2].max(initial=0.0)) for k in snapshots], default=0.0)


def draw_specimen(ax, ds, k: int, title: str, fmax: float | None = None):
    """Discs (``radius``, ``snap_x``, ``snap_y``) and force chains: lines between the centres of
    contacting discs, width proportional to the normal force ``f_n = N + P_s`` (seed Eq. 7), the
    widest line at ``fmax`` [N] (default this snapshot's largest force; pass one value for every
    panel of a picture so that their forces compare)."""
    ci, cj, fn = _contacts(ds, k)
    scale = fmax if fmax is not None else float(fn.max(initial=0.0))
    draw(ax, ds["snap_x"].values[k], ds["snap_y"].values[k], ds["radius"].values, ds["snap_wall_pos"].values[k],
         ci, cj, fn, of_file(ds.attrs), fmax=scale, gid=f"forces:{k}")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    here = float(fn.max(initial=0.0))
    scale_note = "" if fmax is None else f"\nline width ~ f_n, widest = {scale:.3g} N in every panel"
    ax.set_title(f"{title}\nlargest f_n here {here:.3g} N{scale_note or ', line width ~ f_n'}", fontsize=9)


def _specimen(dem, figs, need, title):
    ts = [t for t in dem if t.figures is not None and t.figures & set(figs) and t.wets and need(t)
          and t.ds is not None and "snap_x" in t.ds]
    if not ts:
        raise NotRun(f"no wetting test with snapshots lists any of {', '.join(figs)} in its figures attr")
    t = sorted(ts, key=lambda t: ("11" not in t.figures and "12" not in t.figures, t.test_id))[0]
    c = t.collapse()
    left, right, bottom, top = t.ds["snap_wall_pos"].values[0]
    aspect = float(np.clip((top - bottom) / max(right - left, 1e-12), 0.3, 3.0))
    k0, k1 = _snapshot(t.ds, c["start"], "start:wet"), _snapshot(t.ds, c["end"], "end:wet")
    if k0 == k1:
        raise NotRun(f"{t.test_id} has no separate snapshots at the start and end of its wetting")
    fig, ax = _new(1, 2, size=(10, 5 * aspect + 1.4))
    fmax = max_contact_force(t.ds, (k0, k1))
    for a, k, when in ((ax[0, 0], k0, "before"), (ax[0, 1], k1, "after")):
        r = int(t.ds["snapshot_record"].values[k])
        draw_specimen(a, t.ds, k, f"{when} collapse: record {r}, {t.bond_name} = {t.bond[r]:.3g} {t.bond_unit}",
                      fmax=fmax)
    fig.suptitle(f"{title}: {t.test_id} at p = {c['p']:.3g} kPa, stress ratio {c['ratio']:.3g}")
    return fig


def specimen_iso(dem, lab):
    """Specimen and force chains before/after collapse at constant p (the test of seed Fig 11)."""
    return _specimen(dem, ("11", "6b", "7"), lambda t: t.path == "isotropic", "Specimen, isotropic collapse")


def specimen_shear(dem, lab):
    """Specimen and force chains before/after collapse during shear (the test of seed Fig 12)."""
    return _specimen(dem, ("12", "9", "10", "13"), lambda t: t.shears, "Specimen, collapse during shear")


FIGURES = {
    "fig6a": (fig6a, "Fig. 6a - compression curves e against ln p for each initial P_s, through the settled "
                     "state of each stage"),
    "fig6b": (fig6b, "Fig. 6b - e against ln p with the wetting paths (vertical drops) and the curve "
                     "compressed after wetting at low stress"),
    "fig7": (fig7, "Fig. 7 - collapse progress: change of e against P_s released, one curve per mean stress"),
    "fig8": (fig8, "Fig. 8 - stress ratio and epsv against eps1 with P_s = 0 and 5 N, constant p and sigma3 "
                   f"({WINDOW_NOTE})"),
    "fig9": (fig9, f"Fig. 9 - collapse at different stress ratios during shear ({WINDOW_NOTE})"),
    "fig10": (fig10, f"Fig. 10 - collapse during shear from different initial P_s ({WINDOW_NOTE})"),
    "fig11": (fig11, "Fig. 11 - contact normals and rho before/after collapse at constant p"),
    "fig12": (fig12, "Fig. 12 - contact normals and rho before/after collapse during shear"),
    "fig13": (fig13, "Fig. 13 - contact normals after collapse against the un-wetted specimen at the same strain"),
    "specimen_iso": (specimen_iso, "Specimen and force chains before and after collapse at constant p"),
    "specimen_shear": (specimen_shear, "Specimen and force chains before and after collapse during shear"),
    "lab_compression": (lab_compression, "Laboratory overlay: e/e0 against p (seed Fig. 3 against Fig. 6)"),
    "lab_collapse": (lab_collapse, "Laboratory overlay: collapse de/e0 against p (seed Fig. 3 against Fig. 6b)"),
    "lab_shear": (lab_shear, "Laboratory overlay: q/p against eps1 (seed Figs 4-5 against Figs 8-9)"),
}


def build_figures(dem, lab) -> dict[str, Figure | str]:
    """Every figure of :data:`FIGURES`: a ``Figure``, or the reason it was not run. The DEM tests are
    drawn per base test (:func:`~dem_lab.reports.records.ensembles`: replicates as their mean)."""
    dem = ensembles(dem)
    out: dict[str, Figure | str] = {}
    with rc_context({"axes.formatter.useoffset": False}):
        for name, (fn, _) in FIGURES.items():
            try:
                out[name] = fn(dem, lab)
            except NotRun as exc:
                out[name] = str(exc)
    return out
