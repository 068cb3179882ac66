"""What the figures draw (docs/reports.md, "Curves"): settled states, averaged shear, wetting strokes,
suction labels, one force scale, replicate ensembles. SYNTHETIC result files (tests/report_fixtures.py)."""

from __future__ import annotations

import numpy as np
import pytest
from dem_lab.reports import load_programme
from dem_lab.reports.figures import BAND_LABEL, WET_STYLE, build_figures
from dem_lab.reports.records import SHEAR_WINDOW, combine, ensembles
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import to_hex

try:
    import report_fixtures as rf
except ModuleNotFoundError:      # tests/ collected as a package
    from tests import report_fixtures as rf

M = rf.Model(1)


def _spec(tid, figs, path, b, rec, **kw):
    return dict(test_id=tid, figures=figs, path=path, initial_P_s=float(b), rec=rec, wet_p=kw.pop("wet_p", None),
                wet_stress_ratio=kw.pop("wet_stress_ratio", None), model=M, attrs=kw)


def _write(d, specs):
    d.mkdir(parents=True, exist_ok=True)
    for s in specs:
        ds = rf.dataset(s)
        ds.attrs.update(s["attrs"])
        if "suction" in s["attrs"]:
            ds["suction"][:] = s["attrs"]["suction"]
        ds.to_netcdf(d / f"{s['test_id']}.nc", engine="netcdf4")
    return load_programme(d).tests


def noisy_shear(b=5.0, n=240, seed=0, jump=0.15):
    """Shear at constant p with records that jump by up to ``2 jump`` in stress ratio (unsettled)."""
    rng = np.random.default_rng(seed)
    rec = rf.Records()
    rec.add("set_adhesion", 1, p=0.5, e=0.262, P_s=b, eps1=0.0, eps3=0.0)
    rec.add("compress", 1, p=196.0, e=0.25, P_s=b, eps1=0.005, eps3=0.005)
    eps = np.linspace(1e-4, 0.1, n)
    rec.add("shear", p=196.0, R=M.R(eps, b) + rng.uniform(-jump, jump, n), eps1=0.005 + eps,
            eps3=0.005 + M.dil(eps) - eps, e=0.25 - 1.25 * M.dil(eps), P_s=b, eps_shear=eps)
    return rec


def _lines(ax, label):
    return [ln for ln in ax.get_lines() if ln.get_label() == label]


# -- compression from settled states ---------------------------------------------------------------

def test_compression_points_are_the_end_of_stage_records(tmp_path):
    tests = _write(tmp_path, [_spec("iso_Ps5", "6a", "isotropic", 5, rf.iso_test(M, 5))])
    t = tests[0]
    fig = build_figures(tests, [])["fig6a"]
    (line,) = _lines(fig.axes[0], t.label)
    settled = (t.rec["end_of_stage"] == 1) & (t.rec["stage"] == "compress")
    assert settled.sum() == len(rf.TARGETS) < t.stage_mask("compress").sum()
    np.testing.assert_array_equal(line.get_xdata(), t.rec["p"][settled])
    np.testing.assert_array_equal(line.get_ydata(), t.rec["e"][settled])
    assert line.get_marker() == "o"
    # the records between the states: thin, no marker, no legend entry
    thin = [ln for ln in fig.axes[0].get_lines() if ln.get_xdata().size == t.stage_mask("compress").sum()]
    assert thin and all(ln.get_linewidth() < line.get_linewidth() and ln.get_label().startswith("_") for ln in thin)


# -- shear averaged over a strain window -----------------------------------------------------------

def naive_window_means(t, window):
    """Start state, then the mean of the shear records in each window [k w, (k+1) w) of eps1 from it."""
    s = int(np.argmax(t.stage_mask("shear"))) - 1
    x = t.rec["eps1"][s:] - t.rec["eps1"][s]
    r = t.rec["stress_ratio"][s:]
    xs, rs = [x[0]], [r[0]]
    for k in range(int(x.max() / window) + 1):
        sel = (x >= k * window) & (x < (k + 1) * window)
        sel[0] = False
        if sel.any():
            xs.append(x[sel].mean())
            rs.append(r[sel].mean())
    return np.array(xs), np.array(rs)


def test_shear_curve_is_the_window_average_of_the_records(tmp_path):
    tests = _write(tmp_path, [_spec("shear_cp_Ps5", "8", "constant_p", 5, noisy_shear(n=600))])
    t = tests[0]
    fig = build_figures(tests, [])["fig8"]
    (line,) = _lines(fig.axes[0], t.label)
    x, r = naive_window_means(t, SHEAR_WINDOW)
    np.testing.assert_allclose(line.get_xdata(), x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(line.get_ydata(), r, rtol=0, atol=1e-12)
    # the scatter of the records about the smooth curve is averaged out (about 1 / sqrt(6) of it)
    sh = t.stage_mask("shear")
    x0 = t.rec["eps1"][int(np.argmax(sh)) - 1]
    raw = t.rec["stress_ratio"][sh] - M.R(t.rec["eps1"][sh] - x0, 5)
    drawn = line.get_ydata()[1:] - M.R(line.get_xdata()[1:], 5)
    assert np.ptp(np.diff(t.rec["stress_ratio"][sh])) > 0.3 and np.std(drawn) < 0.5 * np.std(raw)
    assert f"eps1 windows of {SHEAR_WINDOW:g}" in fig.get_suptitle()      # the window is stated


# -- wetting strokes: the test's colour, under the curves ------------------------------------------

def test_wetting_strokes_have_the_test_colour_and_lie_under_the_curves(tmp_path):
    specs = [_spec(f"wet_shear_cp_Ps5_R{r}", "9", "constant_p", 5, rf.shear_test(M, 5, "constant_p", r),
                   wet_stress_ratio=r) for r in (1.3, 1.8)]
    specs.append(_spec("shear_cp_Ps0", "8", "constant_p", 0, rf.shear_test(M, 0, "constant_p")))
    fig = build_figures(_write(tmp_path, specs), [])["fig9"]
    for ax in fig.axes[:2]:
        curves = [ln for ln in ax.get_lines() if np.size(ln.get_xdata()) > 5]
        strokes = [ln for ln in ax.get_lines() if ln.get_linewidth() > 2 and np.size(ln.get_xdata()) == 2]
        assert len(strokes) >= 2
        colours = set()
        for w in strokes:
            x0, y0 = w.get_xdata()[0], w.get_ydata()[0]
            owner = [c for c in curves if np.any(np.isclose(c.get_xdata(), x0) & np.isclose(c.get_ydata(), y0))]
            assert owner, "a wetting stroke starts on the curve it interrupts"
            assert to_hex(w.get_color()) == to_hex(owner[0].get_color())
            assert w.get_zorder() < min(c.get_zorder() for c in curves)
            colours.add(to_hex(w.get_color()))
        assert len(colours) == 2        # R = 1.3 and 1.8 told apart


# -- suction tests labelled by suction --------------------------------------------------------------

def test_suction_test_is_labelled_by_its_suction(tmp_path):
    spec = _spec("suction_s147_p50", "6b,7", "isotropic", 4.95879, rf.iso_test(M, 4.95879, 50), wet_p=50.0,
                 suction=147.0)
    tests = _write(tmp_path, [spec])
    assert tests[0].initial_suction == 147.0
    figs = build_figures(tests, [])
    for name in ("fig6b", "fig7"):
        texts = [t.get_text() for t in figs[name].axes[0].get_legend().get_texts()]
        assert any("s = 147 kPa" in s for s in texts), texts
        assert not any("4.95879" in s for s in texts)


# -- one force scale across the panels of a specimen picture ---------------------------------------

def test_specimen_panels_share_one_force_scale(tmp_path):
    spec = _spec("wet_iso_Ps20_p100", "11", "isotropic", 20, rf.iso_test(M, 20, 100), wet_p=100.0)
    tests = _write(tmp_path, [spec])
    fig = build_figures(tests, [])["specimen_iso"]
    scales = []
    for ax in fig.axes[:2]:
        (lc,) = [c for c in ax.collections if isinstance(c, LineCollection)]
        w = np.asarray(lc.get_linewidths())
        k = int(lc.get_gid().split(":")[1])
        _, _, fn = _contacts(tests[0].ds, k)
        scales.append(fn / (w - 0.2))        # width = 0.2 + 2.8 f_n / scale
    maxima = [s.max() for s in scales]
    np.testing.assert_allclose(np.r_[scales[0], scales[1]], scales[0][0], rtol=1e-9)
    assert maxima[0] == pytest.approx(maxima[1])


def _contacts(ds, k):
    from dem_lab.reports.figures import _contacts as contacts
    return contacts(ds, k)


# -- replicates: mean with a band --------------------------------------------------------------------

def _replicates(d, k=3, de=0.002):
    """``k`` replicates of iso_Ps5 and of a noisy shear, each shifted in e (and with its own noise);
    replicate 1 has an extra record in every compression stage, so positions do not line up."""
    specs = []
    for r in range(k):
        rec = rf.iso_test(M, 5)
        rec.cols["e"] = list(np.array(rec.cols["e"]) + de * (r - 1))
        if r == 1:      # a fourth record in each compress stage, before its closing one
            cols = {c: [] for c in rec.cols}
            n = len(rec.cols["stage"])
            for i in range(n):
                closing = i == n - 1 or rec.cols["first"][i + 1]
                if closing and rec.cols["stage"][i] == "compress":
                    for c in rec.cols:
                        cols[c].append(False if c == "first" else rec.cols[c][i])
                for c in rec.cols:
                    cols[c].append(rec.cols[c][i])
            rec.cols = cols
        attrs = dict(replicate=r, replicates=k, replicate_of="iso_Ps5")
        specs.append(_spec(f"iso_Ps5_r{r}", "6a", "isotropic", 5, rec, **attrs))
        specs.append(_spec(f"shear_Ps5_r{r}", "8", "constant_p", 5, noisy_shear(seed=r, n=200 + 7 * r),
                           replicate=r, replicates=k, replicate_of="shear_Ps5"))
    return _write(d, specs)


def test_replicates_draw_as_mean_with_min_max_band(tmp_path):
    tests = _replicates(tmp_path)
    ens = ensembles(tests)
    assert sorted((e.base_id, e.k) for e in ens) == [("iso_Ps5", 3), ("shear_Ps5", 3)]
    figs = build_figures(tests, [])
    ax = figs["fig6a"].axes[0]
    iso = [t for t in tests if t.base_id == "iso_Ps5"]
    (line,) = [ln for ln in ax.get_lines() if ln.get_gid() == "states:iso_Ps5"]
    assert "mean of 3 replicates" in line.get_label()
    assert not [ln for ln in ax.get_lines() if ln.get_gid() == "path:iso_Ps5"]   # no single path for a mean
    # the naive mean, stage by stage
    per = []
    for t in iso:
        m = (t.rec["end_of_stage"] == 1) & (t.rec["stage"] == "compress")
        per.append((t.rec["p"][m], t.rec["e"][m]))
    np.testing.assert_allclose(line.get_xdata(), np.mean([p for p, _ in per], axis=0))
    np.testing.assert_allclose(line.get_ydata(), np.mean([e for _, e in per], axis=0))
    (band,) = [c for c in ax.collections if isinstance(c, PolyCollection) and c.get_gid() == "band:iso_Ps5"]
    ys = band.get_paths()[0].vertices[:, 1]
    np.testing.assert_allclose([ys.min(), ys.max()], [np.min([e for _, e in per]), np.max([e for _, e in per])])
    assert BAND_LABEL in [t.get_text() for t in ax.get_legend().get_texts()]
    sh = figs["fig8"].axes[0]
    assert [c for c in sh.collections if c.get_gid() == "band:shear_Ps5"]
    (sline,) = [ln for ln in sh.get_lines() if ln.get_gid() == "states:shear_Ps5"]
    one = naive_window_means([t for t in tests if t.base_id == "shear_Ps5"][0], SHEAR_WINDOW)[0]
    assert abs(sline.get_xdata().size - one.size) <= 1      # windows line up despite 200, 207, 214 records


def test_a_run_without_replicates_draws_no_band(tmp_path):
    tests = _write(tmp_path, [_spec("iso_Ps5", "6a", "isotropic", 5, rf.iso_test(M, 5)),
                              _spec("shear_Ps5", "8", "constant_p", 5, noisy_shear())])
    figs = build_figures(tests, [])
    for name in ("fig6a", "fig8"):
        ax = figs[name].axes[0]
        assert not [c for c in ax.collections if str(c.get_gid()).startswith("band:")]
        assert BAND_LABEL not in [t.get_text() for t in ax.get_legend().get_texts()]


def test_combine_matches_states_by_key_not_position():
    a = ([(0, 0), (0, 1), (1, "end")], {"x": np.array([1.0, 2.0, 3.0]), "w": np.array([True, False, True])})
    b = ([(0, 1), (1, "end"), (2, 0)], {"x": np.array([4.0, 5.0, 6.0]), "w": np.array([False, True, False])})
    out = combine([a, b])
    np.testing.assert_array_equal(out["x"], [3.0, 4.0])            # (0,1): (2+4)/2, (1,end): (3+5)/2
    np.testing.assert_array_equal(out["x_lo"], [2.0, 3.0])
    np.testing.assert_array_equal(out["x_hi"], [4.0, 5.0])
    np.testing.assert_array_equal(out["w"], [False, True])


def test_wet_style_is_under_the_state_curves():
    from dem_lab.reports.figures import STATE
    assert WET_STYLE["zorder"] < STATE["zorder"]
