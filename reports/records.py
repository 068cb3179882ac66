"""One test as the reports see it: a table of records, from a DEM result file or a lab CSV.

Both sources reduce to the same per-record columns (``docs/results.md``): ``stage``, ``stage_index``,
``end_of_stage``, ``p``, ``q``, ``stress_ratio``, ``eps1``, ``eps3``, ``epsv``, ``e`` and a *bond*
column: the adhesive force ``P_s`` [N] for DEM (seed Eq. 5) or the matric suction ``s`` [kPa] for
laboratory data (seed section 4.1). Wetting releases the bond at constant net stress (seed section 3.2).
Everything derived here (compression curves, wetting episodes, collapse strains) is shared by the
figures and the claims.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

COLUMNS = ("p", "q", "stress_ratio", "eps1", "eps3", "epsv", "e")
WET = "wet"


@dataclass
class Test:
    """A test: records plus the few attributes that decide which figure and claim it feeds."""

    test_id: str
    origin: str                      # "DEM" or the lab file name
    rec: dict[str, np.ndarray]       # per-record columns, see module docstring
    bond: np.ndarray                 # P_s [N] or s [kPa] per record
    bond_name: str = "P_s"
    bond_unit: str = "N"
    figures: frozenset[str] | None = None   # None: lab data, selected by structure only
    path: str = ""                   # isotropic, constant_p, constant_sigma3
    initial_bond: float = float("nan")
    wet_p: float | None = None
    wet_stress_ratio: float | None = None
    ds: object = None                # the xarray Dataset (DEM only): fabric and snapshots
    synthetic: bool = False
    attrs: dict = field(default_factory=dict)

    def __post_init__(self):
        self.rec["stage"] = np.asarray(self.rec["stage"]).astype(str)
        if not np.isfinite(self.initial_bond):
            self.initial_bond = float(self.bond[0]) if len(self.bond) else float("nan")
        if not self.path:
            self.path = infer_path(self)

    # -- selection -------------------------------------------------------------------------------
    def feeds(self, figures) -> bool:
        """True if the test feeds any of ``figures`` (lab data feeds every figure it can)."""
        return self.figures is None or bool(self.figures & set(figures))

    @property
    def n(self) -> int:
        return len(self.bond)

    def stage_mask(self, *kinds: str) -> np.ndarray:
        return np.isin(self.rec["stage"], kinds)

    @property
    def label(self) -> str:
        return f"{self.bond_name} = {self.initial_bond:g} {self.bond_unit}"

    # -- wetting -----------------------------------------------------------------------------------
    def episodes(self) -> list[tuple[int, int]]:
        """Wetting episodes as (start, end) record indices.

        An episode is a run of consecutive stages that starts with a ``wet`` stage and continues
        through further ``wet`` or ``hold`` stages. ``start`` is the last record before the run (the
        state the specimen was wetted from); ``end`` is the last record of the run.
        """
        stage, out, i = self.rec["stage"], [], 0
        while i < self.n:
            if stage[i] != WET:
                i += 1
                continue
            j = i
            while j + 1 < self.n and stage[j + 1] in (WET, "hold"):
                j += 1
            out.append((max(i - 1, 0), j))
            i = j + 1
        return out

    @property
    def wets(self) -> bool:
        return bool(self.episodes())

    @property
    def shears(self) -> bool:
        return bool(self.stage_mask("shear").any())

    def collapse(self, k: int = 0) -> dict[str, float]:
        """Changes over wetting episode ``k`` (seed Figs 6b, 9, 10): ``de`` = e_before - e_after > 0 for
        collapse; strain increments (compression positive); the stress state wetted at."""
        a, b = self.episodes()[k]
        r = self.rec
        ep = slice(a, b + 1)
        p_wet = self.wet_p if self.wet_p is not None else float(np.nanmedian(r["p"][ep]))
        ratio = self.wet_stress_ratio if self.wet_stress_ratio is not None else float(r["stress_ratio"][a])
        return {"de": r["e"][a] - r["e"][b], "deps1": r["eps1"][b] - r["eps1"][a],
                "deps3": r["eps3"][b] - r["eps3"][a], "depsv": r["epsv"][b] - r["epsv"][a],
                "p": p_wet, "ratio": ratio, "e_after": r["e"][b], "start": a, "end": b}

    # -- curves ------------------------------------------------------------------------------------
    def compression_curve(self, after_wet: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(p [kPa], e) of isotropic compression (seed Fig 6): the compress/hold records before the
        first wetting, or (``after_wet``) the end of the last wetting plus the compression after it."""
        idx = np.arange(self.n)
        comp = self.stage_mask("compress", "hold")
        eps = self.episodes()
        if after_wet:
            if not eps:
                return np.array([]), np.array([])
            end = eps[-1][1]
            sel = (idx == end) | ((idx > end) & comp)
        else:
            sel = comp & (idx < (eps[0][0] + 1 if eps else self.n))
        p, e = self.rec["p"][sel], self.rec["e"][sel]
        ok = np.isfinite(p) & np.isfinite(e) & (p > 0)
        return p[ok], e[ok]

    def shear_curve(self) -> dict[str, np.ndarray]:
        """Records from the start of shear on, strains taken relative to that start (seed Figs 8-10).

        The start is the last record before the first ``shear`` record (the consolidated state).
        """
        first = int(np.argmax(self.stage_mask("shear")))
        s = max(first - 1, 0)
        out = {k: self.rec[k][s:] - (self.rec[k][s] if k.startswith("eps") else 0) for k in COLUMNS}
        out["stage"], out["index"] = self.rec["stage"][s:], np.arange(s, self.n)
        return out

    # -- fabric (DEM only) ---------------------------------------------------------------------------
    def fabric(self, i: int) -> dict | None:
        """Contact normals M(theta), rho per bin, anisotropy and mean rho at record ``i`` (seed Sec. 5),
        or None when the test has no fabric variables (lab data)."""
        ds = self.ds
        if ds is None or "contact_normals" not in ds:
            return None
        def get(k, default=np.nan):
            return ds[k].values[i].astype(float) if k in ds else default
        return {"M": get("contact_normals"), "rho": get("rho_by_angle", None), "a": float(get("fabric_anisotropy")),
                "rho_mean": float(get("rho_mean"))}

    def fabric_at_shear_strain(self, eps: float) -> dict | None:
        """Fabric at axial strain ``eps`` from the start of shear, interpolated linearly between the two
        records that bracket it (seed Fig 13: the same shear strain); None outside the records."""
        c = self.shear_curve()
        x, idx = c["eps1"], c["index"]
        k = np.flatnonzero((x[:-1] <= eps) & (x[1:] >= eps))
        if not k.size or self.fabric(0) is None:
            return None
        k = int(k[0])
        w = 0.0 if x[k + 1] == x[k] else (eps - x[k]) / (x[k + 1] - x[k])
        f0, f1 = self.fabric(int(idx[k])), self.fabric(int(idx[k + 1]))
        return {key: None if f0[key] is None else (1 - w) * f0[key] + w * f1[key] for key in f0}


def infer_path(t: Test) -> str:
    """Stress path of a test without a ``path`` attr: isotropic without shear, else constant p when
    p varies by less than 5 % over the shear records, else constant sigma3."""
    if not t.shears:
        return "isotropic"
    p = t.rec["p"][t.stage_mask("shear")]
    p = p[np.isfinite(p)]
    return "constant_p" if p.size and np.ptp(p) <= 0.05 * np.mean(np.abs(p)) else "constant_sigma3"


def interp_log(p_new, p, y):
    """Interpolate y(p) linearly in ln p, NaN outside the sampled range."""
    p, y = np.asarray(p, float), np.asarray(y, float)
    o = np.argsort(p)
    return np.interp(np.log(p_new), np.log(p[o]), y[o], left=np.nan, right=np.nan)


def same_value(a: float, b: float, rtol: float = 0.05) -> bool:
    return abs(a - b) <= rtol * max(abs(a), abs(b), 1e-12)
