"""One test as the reports see it: a table of records, from a DEM result file or a lab CSV.

Both sources reduce to the same per-record columns (``docs/results.md``): ``stage``, ``stage_index``,
``end_of_stage``, ``p``, ``q``, ``stress_ratio``, ``eps1``, ``eps3``, ``epsv``, ``e`` and a *bond*
column: the adhesive force ``P_s`` [N] for DEM (seed Eq. 5) or the matric suction ``s`` [kPa] for
laboratory data (seed section 4.1). Wetting releases the bond at constant net stress (seed section 3.2).
Everything derived here (compression curves, wetting episodes, collapse strains) is shared by the
figures and the claims.

*States* are what a figure plots as points (docs/reports.md, "Curves"): the settled state that
closes each stage (``end_of_stage``), and for shear stages the records averaged over windows of
axial strain (:data:`SHEAR_WINDOW`), since records taken while a stage runs are not states. The
replicates of one base test (result attr ``replicate_of``, docs/programmes.md) form an
:class:`Ensemble` whose states are the mean over the replicates with the min-max band.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

COLUMNS = ("p", "q", "stress_ratio", "eps1", "eps3", "epsv", "e")
WET = "wet"
#: axial strain window [1] over which the records of a shear stage are averaged into one state
SHEAR_WINDOW = 0.005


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
    def base_id(self) -> str:
        """The test this one replicates (``replicate_of`` attr), else its own id."""
        return str(self.attrs.get("replicate_of") or self.test_id)

    @property
    def initial_suction(self) -> float | None:
        """Suction [kPa] a DEM test in suction mode was bonded with (first finite ``suction`` record)."""
        if self.ds is None or "suction" not in self.ds:
            return None
        s = np.asarray(self.ds["suction"].values, float)
        s = s[np.isfinite(s)]
        return float(s[0]) if s.size else None

    @property
    def label(self) -> str:
        """Legend text: the initial bond, as suction for a DEM test run in suction mode."""
        s = self.initial_suction if self.bond_name == "P_s" else None
        if s is not None:
            return f"s = {s:g} kPa (P_s = {self.initial_bond:.3g} N)"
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
                "p": p_wet, "ratio": ratio, "e_before": r["e"][a], "e_after": r["e"][b], "start": a, "end": b}

    def wetting_states(self, k: int = 0) -> np.ndarray:
        """Record indices of the settled states of wetting episode ``k`` (seed Fig 7): its start and the
        last record at each bond level (each increment held), in order."""
        a, b = self.episodes()[k]
        idx = np.arange(a + 1, b + 1)
        last = np.r_[self.bond[idx][1:] != self.bond[idx][:-1], True]
        return np.r_[a, idx[last]]

    # -- curves ------------------------------------------------------------------------------------
    def compression_curve(self, after_wet: bool = False, settled: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(p [kPa], e) of isotropic compression (seed Fig 6): the compress/hold records before the
        first wetting, or (``after_wet``) the end of the last wetting plus the compression after it;
        with ``settled`` only the records that close a stage (the states; module docstring)."""
        i = self._compression_records(after_wet, settled)
        return self.rec["p"][i], self.rec["e"][i]

    def _compression_records(self, after_wet: bool, settled: bool) -> np.ndarray:
        idx = np.arange(self.n)
        comp = self.stage_mask("compress", "hold")
        eps = self.episodes()
        if after_wet:
            if not eps:
                return idx[:0]
            end = eps[-1][1]
            sel = (idx == end) | ((idx > end) & comp)
        else:
            sel = comp & (idx < (eps[0][0] + 1 if eps else self.n))
        if settled:
            sel &= (self.rec["end_of_stage"] == 1) & ~self.moving_ends()
        p, e = self.rec["p"], self.rec["e"]
        return idx[sel & np.isfinite(p) & np.isfinite(e) & (p > 0)]

    def moving_ends(self) -> np.ndarray:
        """Per record: True where a constant-rate ``compress`` stage ended on reaching its stress
        (``end_reason`` ``stress``): the specimen is still moving there and part of its stress is
        collisional (docs/physics.md, "Constant-rate loading"), so that record is not a settled state."""
        ds = self.ds
        if ds is None or "end_reason" not in ds:
            return np.zeros(self.n, bool)
        return np.asarray(ds["end_reason"].values).astype(str) == "stress"

    def compression_states(self, after_wet: bool = False) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Settled states of :meth:`compression_curve`: (keys, {p, e}); a key is the record's stage index,
        which lines the states of replicates up stage by stage."""
        i = self._compression_records(after_wet, settled=True)
        return self.rec["stage_index"][i], {"p": self.rec["p"][i], "e": self.rec["e"][i]}

    def shear_curve(self) -> dict[str, np.ndarray]:
        """Records from the start of shear on, strains taken relative to that start (seed Figs 8-10).

        The start is the last record before the first ``shear`` record (the consolidated state).
        """
        first = int(np.argmax(self.stage_mask("shear")))
        s = max(first - 1, 0)
        out = {k: self.rec[k][s:] - (self.rec[k][s] if k.startswith("eps") else 0) for k in COLUMNS}
        out["stage"], out["index"] = self.rec["stage"][s:], np.arange(s, self.n)
        return out

    def shear_states(self, window: float = SHEAR_WINDOW) -> tuple[list, dict[str, np.ndarray]]:
        """:meth:`shear_curve` as states: (keys, columns). The records of each ``shear``, ``hold`` or ``load``
        stage are averaged over windows ``[k w, (k + 1) w)`` of the axial strain from the start of shear
        (``w = window``); a stress-controlled stage (hold, load, wet) also gives its closing record, the
        settled state; the first state is the consolidated state the shear starts from.

        Columns: :data:`COLUMNS` (strains from the start of shear), ``index`` (the last record of the
        state) and ``wetting`` (True for states inside a wetting episode). A key ``(stage position,
        window)`` lines the states of replicates up.
        """
        c = self.shear_curve()
        sid, eos, x = self.rec["stage_index"][c["index"]], self.rec["end_of_stage"][c["index"]], c["eps1"]
        groups, keys = [np.array([0])], [(-1, 0)]
        for pos, s in enumerate(dict.fromkeys(sid[1:])):
            rows = np.flatnonzero(sid == s)
            rows = rows[rows > 0]
            kind = c["stage"][rows[0]]
            closing = rows[eos[rows] == 1][-1:] if kind != "shear" else rows[:0]
            if kind in ("shear", "hold", "load"):
                ramp = np.setdiff1d(rows, closing)
                k = np.floor(x[ramp] / window + 1e-9).astype(int)
                for kk in dict.fromkeys(k):
                    groups.append(ramp[k == kk])
                    keys.append((pos, int(kk)))
            if closing.size:
                groups.append(closing)
                keys.append((pos, "end"))
        out = {k: np.array([np.mean(c[k][g]) for g in groups]) for k in COLUMNS}
        out["index"] = np.array([c["index"][g[-1]] for g in groups])
        wet = np.zeros(self.n, bool)
        for a, b in self.episodes():
            wet[a + 1:b + 1] = True
        out["wetting"] = wet[out["index"]]
        return keys, out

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


class Ensemble:
    """The replicates of one base test (same programme test, consecutive specimen seeds), as the figures
    draw them: the mean state over the replicates with the min-max band (``lo``, ``hi``).

    Everything else (selection attributes, fabric, snapshots) is the first replicate's, so an ensemble
    of one draws as the test itself.
    """

    def __init__(self, members: list[Test]):
        self.members = sorted(members, key=lambda t: (int(t.attrs.get("replicate", 0)), t.test_id))

    def __getattr__(self, name):
        if name == "members":   # not set yet (copy, unpickling): no delegation
            raise AttributeError(name)
        return getattr(self.members[0], name)

    @property
    def k(self) -> int:
        """Number of replicates."""
        return len(self.members)

    @property
    def label(self) -> str:
        lab = self.members[0].label
        return lab if self.k == 1 else f"{lab}, mean of {self.k} replicates"

    def compression_states(self, after_wet: bool = False) -> dict[str, np.ndarray]:
        return combine([t.compression_states(after_wet) for t in self.members])

    def shear_states(self, window: float = SHEAR_WINDOW) -> dict[str, np.ndarray]:
        return combine([t.shear_states(window) for t in self.members])

    def wetting_states(self, k: int = 0) -> dict[str, np.ndarray]:
        """Fig 7 states of wetting episode ``k``: bond released and decrease of e, keyed by increment."""
        parts = []
        for t in self.members:
            i = t.wetting_states(k)
            parts.append((np.arange(i.size), {"released": t.bond[i[0]] - t.bond[i],
                                              "de": t.rec["e"][i[0]] - t.rec["e"][i]}))
        return combine(parts)

    def mean_collapse(self, k: int = 0) -> dict[str, float]:
        """:meth:`Test.collapse` averaged over the replicates; ``de_lo``, ``de_hi``: its min and max."""
        cs = [t.collapse(k) for t in self.members]
        out = {key: float(np.mean([c[key] for c in cs])) for key in ("de", "deps1", "deps3", "depsv", "p", "ratio",
                                                                     "e_before", "e_after")}
        out.update(de_lo=float(min(c["de"] for c in cs)), de_hi=float(max(c["de"] for c in cs)))
        return out


def combine(parts: list[tuple]) -> dict[str, np.ndarray]:
    """Mean, min (``<name>_lo``) and max (``<name>_hi``) over replicates of keyed states.

    ``parts``: one ``(keys, {name: array})`` per replicate. States are matched by key (stage, strain
    window, increment), never by position; only keys every replicate reaches are kept, in the first
    replicate's order. Boolean and index columns are the first replicate's.
    """
    maps = [{_hashable(k): i for i, k in enumerate(keys)} for keys, _ in parts]
    keys = [k for k in maps[0] if all(k in m for m in maps[1:])]
    out = {}
    for name, first in parts[0][1].items():
        if first.dtype == bool or name == "index":
            out[name] = first[[maps[0][k] for k in keys]]
            continue
        v = np.array([[cols[name][m[k]] for k in keys] for (_, cols), m in zip(parts, maps, strict=True)], float)
        v = v.reshape(len(parts), len(keys))
        out[name], out[name + "_lo"], out[name + "_hi"] = v.mean(axis=0), v.min(axis=0), v.max(axis=0)
    return out


def _hashable(k):
    return tuple(k) if isinstance(k, list | tuple) else k.item() if isinstance(k, np.generic) else k


def ensembles(tests: list[Test]) -> list[Ensemble]:
    """Group tests by :attr:`Test.base_id` (the ``replicate_of`` attr, else the test id), in first-seen order."""
    groups: dict[str, list[Test]] = {}
    for t in tests:
        groups.setdefault(t.base_id, []).append(t)
    return [Ensemble(g) for g in groups.values()]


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
