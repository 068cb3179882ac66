"""Replay a laboratory CSV in the virtual cell: one programme test per lab test, on the lab's own path.

Each lab test of a CSV (schema ``docs/lab_csv.md``) becomes a programme test (``docs/programmes.md``)
whose stages follow the test's rows; every row is reached at the end of one cell stage (its *anchor*),
so the DEM state that corresponds to a lab row is the closing record of that stage:

- first row: ``set_suction`` to its suction on the specimen as generated (the seed's protocol: the bond
  is in place before loading, section 3.2), then ``compress`` from 1 kPa through the usual steps to its
  stress (a ``set_suction`` first row is the bond only);
- ``compress`` / ``hold`` row: ``compress`` to its p (isotropic) or ``load`` to its sigma1, sigma3;
- ``set_suction`` row: ``set_suction`` to its suction, then a stage holding the current stress state;
- ``wet`` row: the suction falls to the row's value at constant net stress: to zero with
  ``wet`` (one increment), to a positive value with ``set_suction`` then a holding stage. On a shear path
  the first wetting row is preceded by a ``hold`` at that row's principal stress ratio, the state the
  lab wetted at (the DEM's ratio after a strain-controlled shear differs from the lab's);
- ``shear`` row: strain-controlled ``shear`` on the inferred path by the row's axial-strain increment.

Stress mapping (triaxial lab -> biaxial cell): the principal stresses are kept, ``sigma3 = p - q/3``,
``sigma1 = p + 2q/3``, so the principal stress ratio and the confining stress are the lab's and the
cell's mean ``(sigma1 + sigma3)/2`` equals the lab's p on isotropic rows. A constant-p lab shear is
replayed at the cell's constant ``(sigma1 + sigma3)/2`` equal to the lab p where the shear starts.

A CSV that the cell cannot follow is refused with :class:`ReplayError` naming file, row and reason.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dem_lab.bounds import InputError
from dem_lab.paths.sweep import fmt
from dem_lab.reports.labdata import LabDataError, read_lab_csv
from dem_lab.reports.records import Test

#: stresses (kPa) the first compression passes through on its way to the first row's stress
VIA_KPA = (1, 2, 5, 10, 20, 50, 98, 196, 400, 1000, 2000)
#: relative tolerance on "constant net stress" for a wetting row and on "isotropic" (q against p)
STRESS_RTOL = 0.05
#: a row is isotropic when |q| <= ISOTROPIC_RTOL p
ISOTROPIC_RTOL = 1e-3
#: replay settings used unless told otherwise: periodic cells of 200 discs (docs/physics.md,
#: "Representativeness"), quick fidelity, 1 ms stage control (docs/programmes.md)
DEFAULTS = {"n": 200, "boundary": "periodic", "stage_duration_s": 0.001, "replicates": 3, "seed": 0}


class ReplayError(InputError):
    """A lab CSV that the virtual cell cannot replay; the message names the file, the row and why."""


@dataclass
class Step:
    """One lab row and the cell stages that reach it: the row's state is the end of stage ``anchor``,
    the state it is measured from is the end of stage ``start`` (both indices into the test's stages)."""

    row: int            # line number in the CSV
    index: int          # position of the row in its lab test
    lab_stage: str
    anchor: int
    start: int | None   # None for the first row
    compare: tuple[str, ...] = ()   # quantities compared on this row (``QUANTITIES``)


@dataclass
class ReplayTest:
    """A lab test and its programme stages (tables of docs/programmes.md)."""

    lab: Test
    rows: list[int]
    path: str
    stages: list[dict] = field(default_factory=list)
    steps: list[Step] = field(default_factory=list)

    @property
    def test_id(self) -> str:
        return self.lab.test_id


#: quantity -> (record column, what the change means); compared as changes between two states
QUANTITIES = {
    "depsv": "volumetric strain change (compression positive): the relative change of void ratio "
             "de/(1+e), which means the same in 2D and 3D",
    "deps1": "axial strain change, on anisotropic stress states only (wetting during shear)",
    "ratio": "principal stress ratio sigma1/sigma3 at the end of a shear increment",
}


def principal(p: float, q: float) -> tuple[float, float]:
    """Triaxial ``(sigma1, sigma3)`` from ``p = (sigma1 + 2 sigma3)/3``, ``q = sigma1 - sigma3`` (kPa)."""
    return p + 2.0 * q / 3.0, p - q / 3.0


def plan(csv_path) -> list[ReplayTest]:
    """Read a lab CSV and map every test onto cell stages (module docstring); raises
    :class:`ReplayError` (an ``InputError``) for a test the cell cannot follow."""
    path = Path(csv_path)
    try:
        tests = read_lab_csv(path)
    except LabDataError as exc:
        raise ReplayError(str(exc)) from None
    lines = _row_lines(path)
    return [_plan_test(path, t, lines[t.test_id]) for t in tests]


def _row_lines(path: Path) -> dict[str, list[int]]:
    """The line number of every data row, per test id, in file order (the reader has checked the file)."""
    numbered = [(i + 1, ln) for i, ln in enumerate(path.read_text(encoding="utf-8-sig").splitlines())
                if ln.strip() and not ln.lstrip().startswith("#")]
    header = [h.strip().split("[")[0].strip() for h in next(csv.reader([numbered[0][1]]))]
    k = header.index("test_id")
    out: dict[str, list[int]] = {}
    for lineno, ln in numbered[1:]:
        out.setdefault(next(csv.reader([ln]))[k].strip(), []).append(lineno)
    return out


class _Builder:
    """Appends stages and tracks the stress state of the cell (sigma1, sigma3 in kPa) and the suction."""

    def __init__(self, path: Path, row: int):
        self.file, self.row = path, row
        self.stages: list[dict] = []
        self.stress: tuple[float, float] | None = None
        self.suction = math.nan

    def fail(self, why: str):
        raise ReplayError(f"{self.file}: row {self.row}: {why}")

    def add(self, **stage) -> int:
        self.stages.append(stage)
        return len(self.stages) - 1

    def go_to(self, s1: float, s3: float, hold: dict | None = None) -> int:
        """A stage that servoes to (and holds) ``s1``, ``s3``: compress when isotropic, else the
        given ``hold`` (stress ratio on the shear path) or a ``load``."""
        self.stress = (s1, s3)
        if abs(s1 - s3) <= 1e-9 * max(s1, 1.0):
            return self.add(stage="compress", p_kPa=_num(s1))
        if hold is not None:
            return self.add(stage="hold", **hold)
        return self.add(stage="load", sigma1_kPa=_num(s1), sigma3_kPa=_num(s3))


def _num(x: float) -> float:
    """A stress as written into the programme: 6 significant digits."""
    return float(f"{x:.6g}")


def _hold(s1: float, s3: float, path: str, shear_start: dict | None) -> dict | None:
    """A ``hold`` stage's keys for the anisotropic state ``s1``, ``s3`` on the shear path (None before
    any shear: the state is then reached with ``load``)."""
    if shear_start is None or s1 == s3:
        return None
    return {"stress_ratio": _num(s1 / s3), "path": path, **shear_start}


def _plan_test(path: Path, t: Test, rows: list[int]) -> ReplayTest:
    r = t.rec
    rt = ReplayTest(lab=t, rows=rows, path=t.path)
    b = _Builder(path, rows[0])
    shear_start: dict | None = None     # the shear path's held stress: {"p_kPa": ..} or {"sigma3_kPa": ..}
    for i, row in enumerate(rows):
        b.row = row
        kind = str(r["stage"][i])
        p, q, s = float(r["p"][i]), float(r["q"][i]), float(t.bond[i])
        q = 0.0 if not np.isfinite(q) else q
        anisotropic = abs(q) > ISOTROPIC_RTOL * p
        q = q if anisotropic else 0.0
        if not np.isfinite(p) and kind != "set_suction":
            b.fail(f"p is missing: a {kind!r} row needs the net stress it was measured at")
        if not np.isfinite(s):
            b.fail("s is missing: the cell needs the suction of every row")
        s1, s3 = principal(p, q) if np.isfinite(p) else (math.nan, math.nan)
        if np.isfinite(p) and s3 <= 0:
            b.fail(f"sigma3 = p - q/3 = {s3:g} kPa: the cell needs positive principal stresses")
        start = rt.steps[-1].anchor if rt.steps else None
        compare: tuple[str, ...] = ("depsv",)
        if i == 0:
            b.suction = s
            anchor = b.add(stage="set_suction", suction_kPa=_num(s))
            if kind != "set_suction":
                if anisotropic:
                    b.fail(f"the first row has q = {q:g} kPa: a replayed test starts isotropic "
                           "(add its isotropic compression rows first)")
                for v in VIA_KPA:
                    if v < p * (1 - 1e-9):
                        b.add(stage="compress", p_kPa=v)
                anchor = b.go_to(p, p)
            compare = ()
        elif kind in ("compress", "hold"):
            if s != b.suction:
                b.fail(f"the suction changes ({b.suction:g} -> {s:g} kPa) in a {kind!r} row: the cell "
                       "changes suction in 'wet' or 'set_suction' rows only")
            anchor = b.go_to(s1, s3, _hold(s1, s3, rt.path, shear_start))
            compare = ("depsv", "deps1") if anisotropic else ("depsv",)
        elif kind in ("wet", "set_suction"):
            if b.stress is None:
                b.fail(f"a {kind!r} row needs a stress state first (a compress row before it)")
            if kind == "wet" and not s < b.suction:
                b.fail(f"a 'wet' row must lower the suction ({b.suction:g} -> {s:g} kPa); the cell cannot dry")
            if rt.steps[-1].lab_stage == "shear":   # the row's stress state, held on the path, is wetted from
                start = b.go_to(s1, s3, _hold(s1, s3, rt.path, shear_start))
            s1p, s3p = b.stress
            if not (abs(s1 - s1p) <= STRESS_RTOL * s1p and abs(s3 - s3p) <= STRESS_RTOL * s3p):
                b.fail(f"a {kind!r} row changes the net stress (sigma1, sigma3 = {s1p:.4g}, {s3p:.4g} -> "
                       f"{s1:.4g}, {s3:.4g} kPa); the cell wets at constant net stress: put a compress row first")
            b.suction = s
            if kind == "wet" and s == 0.0:
                anchor = b.add(stage="wet", increments=1)
            else:
                b.add(stage="set_suction", suction_kPa=_num(s))
                anchor = b.go_to(s1p, s3p, _hold(s1p, s3p, rt.path, shear_start))
            compare = ("depsv", "deps1") if s1p != s3p else ("depsv",)
        else:   # shear
            if b.stress is None:
                b.fail("a 'shear' row needs a stress state first (a compress row before it)")
            if s != b.suction:
                b.fail(f"the suction changes ({b.suction:g} -> {s:g} kPa) in a 'shear' row")
            e1, e1_prev = float(r["eps1"][i]), float(r["eps1"][rt.steps[-1].index])
            if not (np.isfinite(e1) and np.isfinite(e1_prev)):
                b.fail("eps1 is missing on this shear row or the row before: the cell shears by the "
                       "measured axial strain increment")
            if not 0 < e1 - e1_prev < 0.5:
                b.fail(f"the axial strain increment {e1 - e1_prev:g} must be in (0, 0.5): the cell shears "
                       "in axial compression only")
            if shear_start is None:
                ss1, ss3 = b.stress
                shear_start = ({"p_kPa": _num(0.5 * (ss1 + ss3))} if rt.path == "constant_p"
                               else {"sigma3_kPa": _num(ss3)})
            anchor = b.add(stage="shear", path=rt.path, axial_strain=_num(e1 - e1_prev), **shear_start)
            b.stress = (s1, s3)      # the lab's; the cell's is measured
            compare = ("depsv", "ratio")
        rt.steps.append(Step(row=row, index=i, lab_stage=kind, anchor=anchor, start=start, compare=compare))
    rt.stages = b.stages
    return rt


# ============================================================================ programme text
def _toml_value(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def _table(d: dict) -> str:
    return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in d.items()) + " }"


def programme_text(tests: list[ReplayTest], source: str, name: str = "replay", n: int = DEFAULTS["n"],
                   boundary: str = DEFAULTS["boundary"], seed: int = DEFAULTS["seed"],
                   replicates: int = DEFAULTS["replicates"], stage_duration_s=DEFAULTS["stage_duration_s"],
                   material: dict | None = None, suction_model: dict | None = None,
                   specimen: dict | None = None) -> str:
    """The programme (TOML, docs/programmes.md) that replays ``tests`` at one scale (both scales of the
    file are the same cell). ``material``, ``suction_model`` and ``specimen`` are extra keys of those
    tables (e.g. ``{"phi_pp_deg": 20}``, ``{"b_per_kPa": 0.01}``, ``{"e0": 0.25}``)."""
    lines = [f"# Replay of the lab tests of {source} (dem-lab replay, docs/lab_csv.md \"Replay\")", "",
             "[programme]", f'name = "{name}"',
             f"stage_duration_s = {_toml_value(stage_duration_s)}", f"replicates = {int(replicates)}", "",
             "[specimen]", f"n = {int(n)}", f"seed = {int(seed)}", f'boundary = "{boundary}"']
    lines += [f"{k} = {_toml_value(v)}" for k, v in (specimen or {}).items()]
    for head, extra in (("material", material), ("suction_model", suction_model)):
        if extra:
            lines += ["", f"[{head}]"] + [f"{k} = {_toml_value(v)}" for k, v in extra.items()]
    lines += ["", "[scale.quick.fidelity]", 'preset = "quick"', "[scale.paper.fidelity]", 'preset = "quick"']
    for t in tests:
        lines += ["", "[[test]]", f'id = "{t.test_id}"', 'figures = "lab"',
                  f'description = "lab test {t.test_id} of {source}, rows {t.rows[0]}-{t.rows[-1]}"',
                  f'path = "{t.path}"', "stages = ["]
        lines += [f"    {_table(st)}," for st in t.stages]
        lines.append("]")
    return "\n".join(lines) + "\n"


def stage_labels(t: ReplayTest) -> list[str]:
    """Short text of each programme stage of ``t`` (for the report and the error messages)."""
    return [st["stage"] + " " + " ".join(f"{k}={fmt(v) if not isinstance(v, str) else v}"
                                          for k, v in st.items() if k != "stage") for st in t.stages]


# ============================================================================ running and reading back
def replay(csv_path, out, workers: int | None = 1, dask=None, progress: bool | None = None, command: str = "",
           **settings):
    """Replay every lab test of ``csv_path`` into directory ``out`` (programme ``out/replay.toml``, one
    result file per test and replicate, ``manifest.json``) through :func:`run_programme`; a directory
    that holds the same replay already is continued with :func:`resume_programme`. ``settings`` go
    to :func:`programme_text`. Returns ``(tests, manifest)``."""
    from dem_lab.paths import ProgrammeError, parse_programme, resume_programme, run_programme

    csv_path, out = Path(csv_path), Path(out)
    tests = plan(csv_path)
    text = programme_text(tests, csv_path.name, **settings)
    file = out / "replay.toml"
    if (out / "manifest.json").exists() and file.exists() and file.read_text(encoding="utf-8") == text:
        return tests, resume_programme(out, workers, dask, progress)
    out.mkdir(parents=True, exist_ok=True)
    try:
        prog = parse_programme(text, str(file), "quick")
    except ProgrammeError as exc:   # a value the CSV accepts but the cell does not (docs/limits.md)
        raise ReplayError(f"{csv_path}: the cell cannot run this replay:\n{exc}") from None
    if (out / "manifest.json").exists():
        raise ReplayError(f"{out} holds another run (its replay.toml differs from this replay); choose another --out")
    file.write_text(text, encoding="utf-8")
    return tests, run_programme(prog, out, workers, dask, progress, command=command)


def stage_ends(ds) -> dict[str, np.ndarray]:
    """Per cell stage, the closing record of a result dataset: strains, ``e``, stresses, ``stage``
    (arrays indexed by stage index)."""
    idx = ds["stage_index"].values.astype(int)
    last = np.r_[idx[1:] != idx[:-1], True]
    order = idx[last]
    if not np.array_equal(order, np.arange(order.size)):
        raise ValueError(f"stage indices of the records are not 0..{order.size - 1} in order: {order.tolist()}")
    keys = ("eps1", "eps3", "epsv", "e", "sigma1", "sigma3", "stress_ratio", "p", "stage")
    return {k: ds[k].values[last] for k in keys}


def dem_observations(rt: ReplayTest, ends: dict) -> dict[str, np.ndarray]:
    """The compared quantities (``QUANTITIES``) of each row of ``rt`` from one DEM test's stage ends;
    NaN where a quantity is not compared on that row."""
    out = {k: np.full(len(rt.steps), np.nan) for k in QUANTITIES}
    for j, st in enumerate(rt.steps):
        for k in st.compare:
            if k == "ratio":
                out[k][j] = ends["stress_ratio"][st.anchor]
            else:
                col = "epsv" if k == "depsv" else "eps1"
                out[k][j] = ends[col][st.anchor] - ends[col][st.start]
    return out


def lab_observations(rt: ReplayTest) -> dict[str, np.ndarray]:
    """The same quantities measured in the lab: changes from the previous row, the ratio at the row."""
    r, out = rt.lab.rec, {k: np.full(len(rt.steps), np.nan) for k in QUANTITIES}
    for j, st in enumerate(rt.steps):
        for k in st.compare:
            if k == "ratio":
                out[k][j] = r["stress_ratio"][j]
            else:
                col = "epsv" if k == "depsv" else "eps1"
                out[k][j] = r[col][j] - r[col][j - 1]
    return out


def result_files(out, test_id: str) -> list[Path]:
    """The result files of lab test ``test_id`` in ``out`` (one per replicate, in replicate order)."""
    out = Path(out)
    one = out / f"{test_id}.nc"
    if one.exists():
        return [one]
    reps = sorted(out.glob(f"{test_id}_r*.nc"), key=lambda f: int(f.stem.rsplit("_r", 1)[1]))
    return [f for f in reps if f.stem.rsplit("_r", 1)[1].isdigit()]


def replicate_observations(rt: ReplayTest, out) -> dict[str, np.ndarray]:
    """``{quantity: array (replicates, rows)}`` of the DEM tests replaying ``rt`` in ``out``."""
    from dem_lab.validation import read_dataset

    obs = [dem_observations(rt, stage_ends(read_dataset(f))) for f in result_files(out, rt.test_id)]
    if not obs:
        raise FileNotFoundError(f"{out}: no result file of test {rt.test_id!r}")
    return {k: np.array([o[k] for o in obs]) for k in QUANTITIES}
