"""SYNTHETIC result files for the report tests, written exactly as ``docs/results.md`` specifies.

No simulation is run: the records follow simple closed-form models with known trends. ``trend=+1``
reproduces every qualitative statement of the seed paper (Figs 6-13); ``trend=-1`` reverses each of
them. None of these numbers is a measurement.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr

E0, E_MIN, P0 = 0.262, 0.240, 20.0        # void ratio as made, saturated limit, saturated curve scale [kPa]
TARGETS = [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000]   # compression stage targets [kPa]
EC = 0.04                                 # strain scale of the shear curves [1]
ANGLES = np.arange(7.5, 180, 15.0)        # 12 orientation bins [deg]
N_DISC = 40


class Model:
    """Closed-form trends; ``s = +1`` as in the seed paper, ``s = -1`` every trend reversed."""

    def __init__(self, s: int):
        self.s = s

    # isotropic compression and wetting (Figs 6-7)
    def e_sat(self, p):
        return E_MIN + (E0 - E_MIN) / (1 + np.asarray(p, float) / P0)

    def e_b(self, p, b):
        p = np.asarray(p, float)
        if b == 0:
            return self.e_sat(p)
        if self.s > 0:      # yield stress 20 b kPa, curves converge at high p
            return self.e_sat(p) + (E0 - self.e_sat(p)) * np.exp(-((p / (20.0 * b)) ** 2))
        return self.e_sat(p) + 0.004 * 20 / b   # parallel curves, offset decreasing with b

    def wet_fraction(self):       # share of the gap to the saturated curve closed on wetting
        return 1.0 if self.s > 0 else 0.2

    def release(self, r):         # collapse progress against share of P_s released (Fig 7)
        return r ** 2 if self.s > 0 else np.sqrt(r)

    def e_post(self, p):          # compression after wetting at low stress (curve BCDE)
        return self.e_sat(p) + (0.0 if self.s > 0 else 0.5 * (E0 - E_MIN))

    # shear (Figs 8-10)
    def amp(self, b):
        return 2.0 + (0.08 if self.s > 0 else -0.08) * b

    def R(self, eps, b):
        return 1 + self.amp(b) * (1 - np.exp(-np.asarray(eps, float) / EC))

    def eps_at(self, r, b):
        return -EC * np.log(1 - (r - 1) / self.amp(b))

    def dil(self, eps):
        return 0.3 * eps - 1.5 * eps ** 2

    def collapse_shear(self, r, b):
        """(deps1, depsv) on wetting at stress ratio r from bond b (Figs 9-10)."""
        if self.s > 0:
            return self.eps_at(r, 0) - self.eps_at(r, b), 0.002 * (b / 5) ** 0.6 + 1e-4 * (r - 1.3)
        return 0.004 - 0.004 * (r - 1.3), (0.001 + 0.006 * (r - 1.3)) * 5 / b

    def R_post(self, eps):
        r0 = self.R(eps, 0)
        return r0 if self.s > 0 else 1 + 1.3 * (r0 - 1)

    # fabric (Figs 11-13)
    def fabric(self, eps_shear, e, P_s, wetted):
        nc = 100 + self.s * 2000 * (E0 - e)
        grow = 0.5 * (1 - np.exp(-eps_shear / 0.02))
        a = 0.05 + grow if self.s > 0 else 0.55 - grow + (0.0 if wetted else 0.3)
        rho = 0.3 - self.s * 0.01 * P_s
        th = np.radians(ANGLES)
        m = nc / ANGLES.size * (1 + a * np.cos(2 * (th - np.pi / 2)))
        return m, rho * (1 + 0.1 * np.cos(2 * th)), a, rho


class Records:
    """Accumulate stages of per-record columns; each :meth:`add` is one stage (as each target of a
    programme's compress list is one cell stage), its last record the one that closes it."""

    def __init__(self):
        self.cols = {k: [] for k in ("stage", "p", "R", "eps1", "eps3", "e", "P_s", "eps_shear", "first")}

    def add(self, kind, n=None, **kw):
        n = n or max(np.size(v) for v in kw.values())
        self.cols["stage"] += [kind] * n
        self.cols["first"] += [True] + [False] * (n - 1)
        kw = {"R": 1.0, "eps_shear": 0.0} | kw
        for k in ("p", "R", "eps1", "eps3", "e", "P_s", "eps_shear"):
            self.cols[k] += list(np.broadcast_to(np.asarray(kw[k], float), n))

    def last(self, k):
        return self.cols[k][-1]

    def arrays(self):
        return {k: np.array(v) for k, v in self.cols.items()}


def _iso_strain(e):
    epsv = (E0 - np.asarray(e)) / (1 + E0)
    return epsv / 2, epsv / 2


def _compress(rec, m, b, p_to, e_fn=None):
    p_from = rec.last("p") if rec.cols["p"] else 0.5
    for tgt in [t for t in TARGETS if p_from < t < p_to] + [p_to]:
        ps = np.geomspace(p_from, tgt, 4)[1:]
        e = (e_fn or (lambda p: m.e_b(p, b)))(ps)
        e1, e3 = _iso_strain(e)
        rec.add("compress", p=ps, e=e, P_s=b, eps1=e1, eps3=e3)
        p_from = tgt


def iso_test(m, b, wet_p=None, post=False):
    rec = Records()
    e = m.e_b(0.5, b)
    rec.add("set_adhesion", 1, p=0.5, e=e, P_s=b, eps1=_iso_strain(e)[0], eps3=_iso_strain(e)[1])
    _compress(rec, m, b, wet_p or 2000)
    if wet_p:
        r = np.linspace(0, 1, 9)[1:]
        e0 = rec.last("e")
        e = e0 - m.wet_fraction() * (e0 - m.e_sat(wet_p)) * m.release(r)
        rec.add("wet", p=wet_p, e=e, P_s=b * (1 - r), eps1=_iso_strain(e)[0], eps3=_iso_strain(e)[1])
        rec.add("hold", 1, p=wet_p, e=e[-1], P_s=0.0, eps1=_iso_strain(e[-1])[0], eps3=_iso_strain(e[-1])[1])
        if post:
            _compress(rec, m, 0.0, 2000, m.e_post)
    return rec


def shear_test(m, b, path, wet_ratio=None):
    rec = Records()
    p_c = 196.0 if path == "constant_p" else 98.0
    e = m.e_b(0.5, b)
    rec.add("set_adhesion", 1, p=0.5, e=e, P_s=b, eps1=_iso_strain(e)[0], eps3=_iso_strain(e)[1])
    _compress(rec, m, b, p_c)
    e_c, e1_c, e3_c = rec.last("e"), rec.last("eps1"), rec.last("eps3")

    def add(kind, eps, epsv, R, P_s):
        p = p_c if path == "constant_p" else 98.0 * (1 + R) / 2
        rec.add(kind, p=p, R=R, eps1=e1_c + eps, eps3=e3_c + epsv - eps, e=e_c - (1 + E0) * epsv,
                P_s=P_s, eps_shear=eps)

    if wet_ratio is None:
        eps = np.linspace(0.0025, 0.15, 40)
        add("shear", eps, m.dil(eps), m.R(eps, b), b)
        return rec
    ea = m.eps_at(wet_ratio, b)
    eps = np.linspace(ea / 12, ea, 12)
    add("shear", eps, m.dil(eps), m.R(eps, b), b)
    d1, dv = m.collapse_shear(wet_ratio, b)
    r = np.linspace(0, 1, 7)[1:]
    add("wet", ea + d1 * r, m.dil(ea) + dv * r, np.full(r.size, wet_ratio), b * (1 - r))
    eps = np.linspace(ea + d1, 0.15, 30)[1:]
    add("shear", eps, m.dil(ea) + dv + m.dil(eps) - m.dil(ea + d1), m.R_post(eps), 0.0)
    return rec


def programme_tests(trend: int = 1) -> list[dict]:
    """The synthetic counterpart of the seed's test set: test_id, figures, path, bond, wet state, records."""
    m, out = Model(trend), []

    def t(tid, figs, path, b, rec, wet_p=None, wet_ratio=None):
        out.append(dict(test_id=tid, figures=figs, path=path, initial_P_s=float(b), rec=rec, wet_p=wet_p,
                        wet_stress_ratio=wet_ratio, model=m))

    for b in (0, 5, 10, 20):
        t(f"iso_Ps{b}", "6a,6b" if b == 0 else "6a", "isotropic", b, iso_test(m, b))
    for b, ps in ((5, (2, 50, 100, 400, 2000)), (20, (1, 50, 100, 400, 2000))):
        for p in ps:
            figs = "6b" + (",7" if b == 20 else "") + (",11" if (b, p) == (20, 100) else "")
            t(f"wet_iso_Ps{b}_p{p}", figs, "isotropic", b, iso_test(m, b, p, post=(p == 1)), wet_p=float(p))
    for path, tag in (("constant_p", "cp"), ("constant_sigma3", "cs")):
        for b in (0, 5):
            figs = "8" + (",13" if (tag, b) == ("cp", 5) else "")
            t(f"shear_{tag}_Ps{b}", figs, path, b, shear_test(m, b, path))
        for r in (1.3, 1.5, 1.8):
            figs = "9" + (",10,12,13" if (tag, r) == ("cp", 1.5) else "")
            t(f"wet_shear_{tag}_Ps5_R{r}", figs, path, 5, shear_test(m, 5, path, r), wet_ratio=r)
    t("wet_shear_cp_Ps10_R1.5", "10", "constant_p", 10, shear_test(m, 10, "constant_p", 1.5), wet_ratio=1.5)
    return out


def _var(v, dims, units, long_name):
    return xr.Variable(dims, v, {"units": units, "long_name": long_name})


def _discs(seed=0):
    """40 discs (half 2.5 mm, half 4.5 mm radius: mean 3.5 mm) on a jittered 8 x 5 grid."""
    rng = np.random.default_rng(seed)
    r = np.where(np.arange(N_DISC) % 2 == 0, 0.0025, 0.0045)
    gx, gy = np.meshgrid(np.arange(8), np.arange(5))
    x = 0.0045 + gx.ravel() * 0.0092 + rng.uniform(-5e-4, 5e-4, N_DISC)
    y = 0.0045 + gy.ravel() * 0.0092 + rng.uniform(-5e-4, 5e-4, N_DISC)
    return r, x, y


def dataset(spec: dict, thickness: float = 0.011) -> xr.Dataset:
    """One result file's Dataset, every variable of ``docs/results.md`` with units and long_name."""
    m, a = spec["model"], spec["rec"].arrays()
    n = a["p"].size
    R, p = a["R"], a["p"]
    s3 = 2 * p / (1 + R)
    s1 = R * s3
    stage = a["stage"].astype(object)
    change = a["first"].astype(bool)
    stage_index = np.cumsum(change) - 1
    end = np.r_[change[1:], True].astype(np.int32)
    wetted = "wet" in set(a["stage"])
    fab = [m.fabric(es, e, ps, wetted) for es, e, ps in zip(a["eps_shear"], a["e"], a["P_s"], strict=True)]
    rec = ("record",)
    v = {
        "time": _var(np.arange(n) * 1e-3, rec, "s", "simulated time"),
        "step": _var(np.arange(n) * 5000, rec, "1", "DEM step count"),
        "stage": _var(stage, rec, "", "stage kind"),
        "stage_index": _var(stage_index.astype(np.int32), rec, "1", "stage number"),
        "end_of_stage": _var(end, rec, "1", "record closes a stage"),
        "end_reason": _var(np.where(stage == "shear", "strain", "equilibrium").astype(object), rec, "",
                           "what ended the stage"),
        "sigma1": _var(s1, rec, "kPa", "axial net stress (walls)"),
        "sigma3": _var(s3, rec, "kPa", "lateral net stress (walls)"),
        "sigma1_contact": _var(s1 * 1.01, rec, "kPa", "axial net stress (Love-Weber)"),
        "sigma3_contact": _var(s3 * 1.01, rec, "kPa", "lateral net stress (Love-Weber)"),
        "p": _var(p, rec, "kPa", "mean stress"),
        "q": _var(s1 - s3, rec, "kPa", "deviator stress"),
        "stress_ratio": _var(R, rec, "1", "principal stress ratio"),
        "eps1": _var(a["eps1"], rec, "1", "axial strain"),
        "eps3": _var(a["eps3"], rec, "1", "lateral strain"),
        "epsv": _var(a["eps1"] + a["eps3"], rec, "1", "volumetric strain"),
        "e": _var(a["e"], rec, "1", "void ratio"),
        "P_s": _var(a["P_s"], rec, "N", "adhesive force per contact"),
        "suction": _var(np.full(n, np.nan), rec, "kPa", "matric suction"),
        "coordination": _var(np.full(n, 4.0), rec, "1", "contacts per disc"),
        "coordination_mech": _var(np.full(n, 4.2), rec, "1", "contacts per disc without rattlers"),
        "bridges": _var(np.zeros(n), rec, "1", "capillary bridges across a gap per disc"),
        "fabric_anisotropy": _var(np.array([f[2] for f in fab]), rec, "1", "fabric anisotropy"),
        "unbalanced_force": _var(np.full(n, 1e-3), rec, "1", "unbalanced force ratio"),
        "inertial_number": _var(np.full(n, 1e-5), rec, "1", "inertial number"),
        "kinetic_energy": _var(np.full(n, 1e-9), rec, "J", "kinetic energy"),
        "rho_mean": _var(np.array([f[3] for f in fab]), rec, "1", "mean stability index"),
        "max_overlap": _var(np.full(n, 1e-4), rec, "1", "largest overlap / smaller radius"),
        "contact_normals": _var(np.array([f[0] for f in fab]), ("record", "angle"), "1", "contacts per bin"),
        "rho_by_angle": _var(np.array([f[1] for f in fab]), ("record", "angle"), "1", "mean rho per bin"),
    }
    # snapshots at the end of every stage and the start of every wetting stage
    snaps = [(int(i), f"end:{a['stage'][i]}") for i in np.flatnonzero(end)]
    snaps += [(int(i), "start:wet") for i in np.flatnonzero(change & (a["stage"] == "wet"))]
    snaps.sort()
    r, x0, y0 = _discs()
    sx = np.array([x0 * (1 - a["eps3"][i]) for i, _ in snaps])
    sy = np.array([y0 * (1 - a["eps1"][i]) for i, _ in snaps])
    d = np.hypot(x0[:, None] - x0[None], y0[:, None] - y0[None]) - (r[:, None] + r[None])
    ci, cj = np.nonzero(np.triu(d < 0.0025, 1))
    ns, nc = len(snaps), ci.size + 4
    pad_i, pad_j, fn = (np.full((ns, nc), -1, np.int32), np.full((ns, nc), -1, np.int32), np.full((ns, nc), np.nan))
    rng = np.random.default_rng(1)
    for k, (i, _) in enumerate(snaps):
        pad_i[k, :ci.size], pad_j[k, :cj.size] = ci, cj
        fn[k, :ci.size] = (p[i] * 0.3 + a["P_s"][i]) * rng.uniform(0.1, 1.0, ci.size)
    walls = np.array([[0.0, 0.0736 * (1 - a["eps3"][i]), 0.0, 0.046 * (1 - a["eps1"][i])] for i, _ in snaps])
    v.update({
        "snapshot_record": _var(np.array([i for i, _ in snaps], np.int32), ("snapshot",), "1", "record index"),
        "snapshot_label": _var(np.array([lab for _, lab in snaps], object), ("snapshot",), "", "snapshot label"),
        "radius": _var(r, ("particle",), "m", "disc radius"),
        "snap_x": _var(sx, ("snapshot", "particle"), "m", "disc centre x"),
        "snap_y": _var(sy, ("snapshot", "particle"), "m", "disc centre y"),
        "snap_wall_pos": _var(walls, ("snapshot", "wall"), "m", "wall positions"),
        **{f"snap_{k}": _var(rng.normal(0, 1e-4, sx.shape).astype(np.float32), ("snapshot", "particle"), u, k)
           for k, u in (("vx", "m/s"), ("vy", "m/s"), ("omega", "rad/s"))},
        "snap_contact_i": _var(pad_i, ("snapshot", "contact"), "1", "contact disc i"),
        "snap_contact_j": _var(pad_j, ("snapshot", "contact"), "1", "contact disc j"),
        "snap_contact_fn": _var(fn, ("snapshot", "contact"), "N", "contact normal force N + P_s"),
    })
    attrs = {"dem_lab_version": "0.1.0", "seed": 0, "material_thickness": thickness,
             "material_kn": 9.0e9, "specimen_protocol": "SYNTHETIC (tests/report_fixtures.py)",
             "specimen_n": N_DISC, "specimen_e_target": E0, "specimen_e_achieved": E0, "cell_fidelity": "synthetic",
             "suction_a": 1.0, "suction_b": 0.01, "suction_P_s_mode": "paper",
             "thickness_convention": "SYNTHETIC: forces per slab of thickness material_thickness",
             "test_id": spec["test_id"], "programme": "SYNTHETIC", "scale": "tiny", "figures": spec["figures"],
             "initial_P_s": spec["initial_P_s"], "path": spec["path"]}
    if spec["wet_p"] is not None:
        attrs["wet_p"] = spec["wet_p"]
    if spec["wet_stress_ratio"] is not None:
        attrs["wet_stress_ratio"] = spec["wet_stress_ratio"]
    return xr.Dataset(v, coords={"angle": _var(ANGLES, ("angle",), "degree", "orientation bin centre")},
                      attrs=attrs)


def write_programme(directory, trend: int = 1, omit=(), thickness: float | None = None) -> Path:
    """Write ``manifest.json`` and one ``<test_id>.nc`` per synthetic test (netCDF4 engine).

    ``omit``: test_id prefixes to leave out (their figures and claims then have no inputs).
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    status = {}
    for spec in programme_tests(trend):
        tid = spec["test_id"]
        if any(tid.startswith(o) for o in omit):
            status[tid] = "skipped"
            continue
        th = thickness if thickness is not None else (0.011 if trend > 0 else 0.03)
        dataset(spec, th).to_netcdf(d / f"{tid}.nc", engine="netcdf4")
        status[tid] = "done"
    (d / "manifest.json").write_text(json.dumps({
        "programme": "SYNTHETIC test programme", "versions": {"dem_lab": "0.1.0"}, "seeds": {"specimen": 0},
        "tests": {k: {"status": v} for k, v in status.items()}}, indent=1))
    return d


def write_lab_csv(path, trend: int = 1) -> Path:
    """A SYNTHETIC laboratory CSV (``docs/lab_csv.md``): the same trends in clay-like units.

    e is scaled to a Kaolin-like e0 of 1.35, the bond becomes suction s = P_s x 147/20 kPa, and q is the
    triaxial deviator of the same principal stress ratio. Strains are written in percent.
    """
    lines = ["# SYNTHETIC laboratory data generated by tests/report_fixtures.py - not measurements",
             "test_id,stage,p [kPa],q [kPa],s [kPa],e [1],eps1 [%],eps3 [%],epsv [%]"]
    for spec in programme_tests(trend):
        a = spec["rec"].arrays()
        s3 = 3 * a["p"] / (a["R"] + 2)
        for k in range(a["p"].size):
            stage = "set_suction" if a["stage"][k] == "set_adhesion" else a["stage"][k]
            vals = (a["p"][k], s3[k] * (a["R"][k] - 1), a["P_s"][k] * 147 / 20, a["e"][k] * 1.35 / E0,
                    100 * a["eps1"][k], 100 * a["eps3"][k], 100 * (a["eps1"][k] + a["eps3"][k]))
            lines.append(",".join([spec["test_id"], stage] + [repr(float(x)) for x in vals]))
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path
