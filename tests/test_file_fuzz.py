"""Result files from anyone cannot crash the lab (docs/limits.md, "Result files").

Real saved cells, one walled (120 discs) and one periodic (50 discs), are mutated the ways a shared
file goes wrong: particle and contact arrays cut short, dtypes swapped, variables and attributes
dropped, NaN, infinite and huge values, wrong or missing format versions, corrupt JSON attributes,
a broken pair table, damaged bytes. Each mutated file goes through ``TriaxialCell.restore`` (and,
when restore accepts it, a few hundred DEM steps of a stage), the report's loader and the VTK export.
Each must refuse the file with a ``RestoreError`` naming it, or run: never a crash, never another
exception. The probes run in one subprocess, so that a segfault (what a cut file used to give)
fails this test instead of killing pytest.

Also the single reproductions of issue defects: a cut file on ``restore`` + ``compress``, a corrupt
``state_json``, a missing ``step_count`` or ``suction_track_void_ratio``, ``export --vtk`` of a
foreign netCDF; the format version written and checked; and a valid file restoring exactly as before.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from dem_lab import Fidelity, RestoreError, Specimen, StageError, TriaxialCell
from dem_lab.cli import main as cli
from dem_lab.validation import FILE_FORMAT, FORMAT_ATTR

ROOT = Path(__file__).resolve().parents[1]
STAGE_STEPS = 300   # DEM steps of the stage a restored mutant runs


def _saved(path: Path, boundary: str) -> Path:
    n = 120 if boundary == "walls" else 50
    cell = TriaxialCell(Specimen.generate(n=n, seed=7, boundary=boundary), fidelity=Fidelity.quick(), progress=False)
    cell.set_adhesion(5.0)
    cell.compress(p=20, duration=2e-4)
    cell.save(path)
    return path


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("fuzz_sources")
    return {b: _saved(d / f"{b}.nc", b) for b in ("walls", "periodic")}


def _load(path) -> xr.Dataset:
    with xr.open_dataset(path, engine="netcdf4") as ds:
        ds = ds.load()
    for v in ds.variables.values():
        v.encoding = {}   # write what the mutation holds, not the dtype the file had
    return ds


# -- the mutations -----------------------------------------------------------------------------------------
def _set(ds, name, values, dims=None):
    out = ds.copy()
    out[name] = (dims or ds[name].dims, values, ds[name].attrs)
    return out


def _with_attr(ds, name, value):
    out = ds.copy()
    out.attrs = {**ds.attrs, name: value}
    return out


def _without_attr(ds, name):
    out = ds.copy()
    out.attrs = {k: v for k, v in ds.attrs.items() if k != name}
    return out


def _poke(ds, name, value, where=0):
    a = ds[name].values.copy()
    a.reshape(-1)[where % a.size] = value
    return _set(ds, name, a)


def _json_edit(ds, name, edit):
    obj = json.loads(ds.attrs[name])
    edit(obj)
    return _with_attr(ds, name, json.dumps(obj))


def mutations(ds: xr.Dataset) -> list[tuple[str, str, xr.Dataset]]:
    """``(kind, name, mutated Dataset)``: every mutation of one saved cell, deterministic."""
    out: list[tuple[str, str, xr.Dataset]] = []
    kind = ""

    def add(name, mutant):
        out.append((kind, name, mutant))

    n, n_pair, n_contact = ds.sizes["particle"], ds.sizes["pair"], ds.sizes["contact"]
    # truncated arrays: every particle (or contact) array at once, and one array alone
    kind = "truncate"
    for k in (0, 1, n // 2, n - 1):
        add(f"isel particle[:{k}]", ds.isel(particle=slice(0, k)))
    for k in (0, 1, n_pair // 2, n_pair - 1):
        add(f"isel pair[:{k}]", ds.isel(pair=slice(0, k)))
    for k in (0, n_contact // 2):
        add(f"isel contact[:{k}]", ds.isel(contact=slice(0, k)))
    add("isel snapshot[:0]", ds.isel(snapshot=slice(0, 0)))
    add("isel record[:1]", ds.isel(record=slice(0, 1)))
    for name in [v for v in ds.variables if "particle" in ds[v].dims or "pair" in ds[v].dims]:
        dim = ds[name].dims[0]
        if dim in ("particle", "pair"):
            cut = ds[name].values[: ds.sizes[dim] // 2]
            add(f"cut {name}", _set(ds, name, cut, (f"{dim}_cut", *ds[name].dims[1:])))
    # swapped dtypes
    kind = "dtype"
    for name in ds.variables:
        a = ds[name].values
        if a.dtype.kind == "f":
            add(f"{name} as float32", _set(ds, name, a.astype(np.float32)))
            if np.isfinite(a).all():
                add(f"{name} as int64", _set(ds, name, a.astype(np.int64)))
        elif a.dtype.kind == "i":
            add(f"{name} as float64", _set(ds, name, a.astype(np.float64)))
            add(f"{name} as int32", _set(ds, name, a.astype(np.int32)))
            add(f"{name} as text", _set(ds, name, a.astype(str).astype(object)))
        else:
            add(f"{name} as int64", _set(ds, name, np.zeros(a.shape, np.int64)))
    # dropped variables and attributes
    kind = "drop"
    for name in ds.variables:
        if name not in ds.dims:
            add(f"drop {name}", ds.drop_vars(name))
    kind = "drop attr"
    for name in ds.attrs:
        add(f"drop attr {name}", _without_attr(ds, name))
    # NaN, infinite, huge and negative values
    kind = "value"
    for name in ds.variables:
        a = ds[name].values
        if a.size == 0 or name in ds.dims:
            continue
        if a.dtype.kind == "f":
            for value in (np.nan, np.inf, -np.inf, 1e300, -1e300):
                add(f"{name}[0] = {value}", _poke(ds, name, value))
            add(f"{name}[-1] *= 1e6", _poke(ds, name, a.reshape(-1)[-1] * 1e6, -1))
        elif a.dtype.kind == "i":
            for value in (-1, -(2**62), 2**62, n):
                add(f"{name}[0] = {value}", _poke(ds, name, value))
    kind = "attr value"
    for name in ("material_kn_pp", "cell_dt_fraction", "suction_a", "stage_duration", "cell_n_angle_bins",
                 "suction_track_void_ratio", "cell_mass_scale", "cell_local_damping"):
        for value in (np.nan, np.inf, -1.0, 1e300, "text"):
            add(f"attr {name} = {value!r}", _with_attr(ds, name, value))
    # format versions
    kind = "version"
    for value in (0, 2, -1, 99, 1.5, "1", "one"):
        add(f"{FORMAT_ATTR} = {value!r}", _with_attr(ds, FORMAT_ATTR, value))
    add(f"no {FORMAT_ATTR}", _without_attr(ds, FORMAT_ATTR))
    # corrupt JSON attributes
    kind = "json"
    json_attrs = [a for a in ("state_json", "specimen_json", "cell_initial_wall_pos", "cell_initial_shape")
                  if a in ds.attrs]
    for name in json_attrs:
        text = ds.attrs[name]
        for label, bad in (("cut", text[: len(text) // 2]), ("empty", ""), ("null", "null"), ("list", "[1, 2]"),
                           ("object", "{}"), ("number", "7"), ("string", '"x"'), ("nested", "[" * 5000)):
            add(f"{name} {label}", _with_attr(ds, name, bad))
    kind = "state_json"
    st = json.loads(ds.attrs["state_json"])
    for key in st:
        add(f"state_json without {key}", _json_edit(ds, "state_json", lambda o, k=key: o.pop(k)))
        for value in ("text", None, -1, 1e300, [1], True):
            add(f"state_json {key} = {value!r}",
                        _json_edit(ds, "state_json", lambda o, k=key, v=value: o.__setitem__(k, v)))
    # a broken pair table: out of order, repeated, i >= j
    kind = "pairs"
    pi, pj = ds["state_pair_i"].values, ds["state_pair_j"].values
    swapped = _set(_set(ds, "state_pair_i", pi[::-1].copy()), "state_pair_j", pj[::-1].copy())
    add("pairs reversed", swapped)
    add("pair repeated", _set(_set(ds, "state_pair_i", np.r_[pi[:1], pi[:-1]]), "state_pair_j",
                                      np.r_[pj[:1], pj[:-1]]))
    add("pair i = j", _poke(ds, "state_pair_j", pi[0]))
    add("pair i > j", _set(_set(ds, "state_pair_i", pj.copy()), "state_pair_j", pi.copy()))
    # the walls or the cell
    kind = "boundary"
    if "state_wall_pos" in ds:
        w = ds["state_wall_pos"].values
        add("walls crossed", _set(ds, "state_wall_pos", w[[1, 0, 2, 3]]))
        add("walls inside the discs", _set(ds, "state_wall_pos", 0.5 * (w + w.mean())))
        add("walls 1e6 m apart", _set(ds, "state_wall_pos", w * 1e6))
    else:
        h = ds["state_cell_h"].values
        add("cell flat", _set(ds, "state_cell_h", np.array([[h[0, 0], h[0, 0]], [0.0, 0.0]])))
        add("cell mirrored", _set(ds, "state_cell_h", h[:, ::-1].copy()))
        add("cell 1e6 x", _set(ds, "state_cell_h", h * 1e6))
        add("cell 3 x smaller", _set(ds, "state_cell_h", h / 3))
        add("cell gradient 1e9 /s", _set(ds, "state_cell_grad", np.full((2, 2), 1e9)))
    add("boundary = 'walls ' (typo)", _with_attr(ds, "boundary", "walls "))
    other = "walls" if ds.attrs.get("boundary") == "periodic" else "periodic"
    add(f"boundary = {other!r}", _with_attr(ds, "boundary", other))
    return out


# -- the probe of one file (run in the subprocess) ------------------------------------------------------------
def probe(path: Path, out_dir: Path) -> dict:
    """What restore (+ a stage), the report loader and the VTK export do with ``path``: ``refused`` (a
    ``RestoreError`` naming the file), ``ran``, ``stage_error`` (the DEM stopped the stage with its
    documented error), or ``unnamed: ...`` / ``traceback: ...`` (failures of the contract)."""
    import traceback

    from dem_lab.export import export_vtk
    from reports.load import read_result

    def run(fn):
        try:
            fn()
        except RestoreError as exc:
            return "refused" if str(path) in str(exc) and exc.reason else f"unnamed: {exc}"
        except StageError:
            return "stage_error"
        except Exception:  # noqa: BLE001 - any other exception breaks the contract; report it
            return "traceback: " + traceback.format_exc(limit=-4)
        return "ran"

    def restore_and_step():
        cell = TriaxialCell.restore(path, progress=False)
        cell.compress(p=25, duration=STAGE_STEPS * cell.sim.dt)

    return {"restore": run(restore_and_step), "report": run(lambda: read_result(path)),
            "export": run(lambda: export_vtk(path, out_dir / path.stem))}


#: mutations probed per source file by the default run (CI cost: about 0.2 s of CPU each, mostly reading
#: netCDF three times); ``pytest -m validate`` probes all of them (about 750 per file)
PER_FILE = 104
#: mutations that must be refused by restore (not merely survived); always among those probed
MUST_REFUSE = ("isel particle[:60]", "isel particle[:25]", "isel pair[:1]", "isel pair[:0]", "cut state_pos",
               "cut state_pair_i", "drop state_omega", "drop attr state_json", "state_json cut",
               "state_json without step_count", f"{FORMAT_ATTR} = 2", "state_pos[0] = nan", "state_vel[0] = 1e+300",
               "state_pair_i as float64", "pairs reversed", "pair repeated", "pair i > j", "walls 1e6 m apart",
               "cell 1e6 x", "cell flat")


def select(muts: list, count: int | None) -> list:
    """``count`` of the mutations (all for None): every one of ``MUST_REFUSE``, the rest spread evenly
    over each kind's list, in proportion to its length (at least one of each kind)."""
    if count is None:
        return muts
    chosen = {name for _, name, _ in muts if name in MUST_REFUSE}
    share = (count - len(chosen)) / len(muts)
    kinds: dict[str, list[str]] = {}
    for kind, name, _ in muts:
        kinds.setdefault(kind, []).append(name)
    for names in kinds.values():
        picks = np.linspace(0, len(names) - 1, max(1, round(share * len(names)))).round().astype(int)
        chosen.update(names[i] for i in picks)
    return [m for m in muts if m[1] in chosen]


def _damaged(data: bytes) -> list[tuple[str, bytes]]:
    third = len(data) // 3
    return [("bytes cut in half", data[: len(data) // 2]), ("empty file", b""),
            ("bytes zeroed in the middle", data[:third] + bytes(1000) + data[third + 1000:])]


def _worker(sources: list[str], work: str, count: int | None) -> None:
    """Probe the mutations of each source file; one JSON line per mutation (and one before it, so that
    the parent names the mutation a crash happened on)."""
    work_dir = Path(work)
    for src in sources:
        ds = _load(src)
        tag = ds.attrs.get("boundary", "walls")
        probes = [(name, m) for _, name, m in select(mutations(ds), count)] + _damaged(Path(src).read_bytes())
        for k, (name, mutant) in enumerate(probes):
            path = work_dir / f"{tag}_{k:04d}.nc"
            print(json.dumps({"start": name, "boundary": tag}), flush=True)
            if isinstance(mutant, bytes):
                path.write_bytes(mutant)
            else:
                try:
                    mutant.to_netcdf(path, engine="netcdf4")
                except (TypeError, ValueError) as exc:   # netCDF cannot hold it: no file, nothing to probe
                    print(json.dumps({"mutation": name, "boundary": tag, "unwritable": str(exc)[:100]}), flush=True)
                    continue
            print(json.dumps({"mutation": name, "boundary": tag, **probe(path, work_dir / "vtk")}), flush=True)
            path.unlink()


def fuzz(sources: dict[str, Path], work: Path, count: int | None) -> dict:
    """Run :func:`_worker` in a subprocess and check its outcome (module docstring); returns the
    counts of restore's outcomes per boundary."""
    work.mkdir()
    code = (f"import sys; sys.path[:0] = [{str(ROOT)!r}, {str(ROOT / 'tests')!r}]\n"
            f"import test_file_fuzz\n"
            f"test_file_fuzz._worker({[str(p) for p in sources.values()]!r}, {str(work)!r}, {count!r})")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=3600)
    lines = [json.loads(x) for x in proc.stdout.splitlines() if x.startswith("{")]
    started = [x for x in lines if "start" in x]
    assert proc.returncode == 0, (f"the probe process died (rc {proc.returncode}) on mutation "
                                  f"{started[-1] if started else None}:\n{proc.stderr[-3000:]}")
    results = [x for x in lines if "mutation" in x and "unwritable" not in x]
    assert len(results) == len(started) - sum("unwritable" in x for x in lines)
    broken = [x for x in results if any(x[k] not in ("refused", "ran", "stage_error")
                                        for k in ("restore", "report", "export"))]
    assert not broken, f"{len(broken)} of {len(results)} mutations broke the contract:\n" + "\n".join(
        json.dumps(x)[:1500] for x in broken[:8])
    for must in MUST_REFUSE:
        hits = [x for x in results if x["mutation"] == must]
        assert all(x["restore"] == "refused" for x in hits), (must, hits)
    by_boundary = {b: [x for x in results if x["boundary"] == b] for b in ("walls", "periodic")}
    return {b: {k: sum(x["restore"] == k for x in v) for k in ("refused", "ran", "stage_error")}
            for b, v in by_boundary.items()}


def test_mutated_files_are_refused_or_run_never_crash(sources, tmp_path):
    counts = fuzz(sources, tmp_path / "work", PER_FILE)
    assert sum(sum(c.values()) for c in counts.values()) >= 200 and all(sum(c.values()) >= 100
                                                                          for c in counts.values()), counts
    assert all(c["refused"] > 0.3 * sum(c.values()) for c in counts.values()), counts
    print(counts)


@pytest.mark.validate
def test_every_mutation_is_refused_or_runs(sources, tmp_path):
    """All of the mutations (about 1500), not the default run's share."""
    counts = fuzz(sources, tmp_path / "work", None)
    assert all(sum(c.values()) >= 700 for c in counts.values()), counts
    print(counts)


# -- the reproductions ---------------------------------------------------------------------------------
def test_a_cut_file_is_refused_before_compress(sources, tmp_path):
    """Defect 1: ``isel(particle=slice(0, 50))`` then ``restore`` + ``compress(p=20)`` corrupted memory
    (double free, LLVM abort, IndexError); now restore refuses the file, naming it and what is wrong."""
    cut = tmp_path / "cut.nc"
    _load(sources["walls"]).isel(particle=slice(0, 50)).to_netcdf(cut)
    with pytest.raises(RestoreError, match=rf"^{cut}: .*must be in \[-1, 49\]"):
        TriaxialCell.restore(cut).compress(p=20)


def test_report_names_a_cut_file_and_leaves_it_out(sources, tmp_path, capsys):
    """The report reads no file that fails the checks: the cut file is named on stderr with its first
    inconsistency, and with nothing else to report the command exits 2 (docs/limits.md)."""
    _load(sources["periodic"]).isel(particle=slice(0, 25)).to_netcdf(tmp_path / "cut.nc")
    assert cli(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"dem-lab report: {tmp_path / 'cut.nc'}: not a readable result file (snap_contact_i = " in err


@pytest.mark.parametrize("edit, words", [
    (lambda ds: ds.attrs.__setitem__("state_json", ds.attrs["state_json"][:-5]),
     "attribute state_json is not valid JSON"),
    (lambda ds: ds.attrs.__setitem__("state_json", json.dumps(
        {k: v for k, v in json.loads(ds.attrs["state_json"]).items() if k != "step_count"})),
     "state_json has no 'step_count'"),
    (lambda ds: ds.attrs.pop("suction_track_void_ratio"), "no attribute suction_track_void_ratio"),
    (lambda ds: ds.attrs.__setitem__(FORMAT_ATTR, FILE_FORMAT + 1),
     rf"{FORMAT_ATTR} = {FILE_FORMAT + 1}: this dem-lab reads file format {FILE_FORMAT} \(written by a newer dem-lab"),
])
def test_restore_refusals_name_the_file(sources, tmp_path, edit, words):
    """Defect 2: these were a bare JSONDecodeError or KeyError without the file's name, and no version
    was checked."""
    ds = _load(sources["walls"])
    edit(ds)
    bad = tmp_path / "bad.nc"
    ds.to_netcdf(bad)
    with pytest.raises(RestoreError, match=rf"^{bad}: {words}") as exc:
        TriaxialCell.restore(bad)
    assert isinstance(exc.value, ValueError) and exc.value.path == str(bad)


def test_export_of_a_foreign_netcdf_exits_2(tmp_path, capsys):
    """Defect 8: ``dem-lab export --vtk`` of a netCDF that is not a result file exited 0."""
    foreign = tmp_path / "foreign.nc"
    xr.Dataset({"x": ("i", [1.0, 2.0])}).to_netcdf(foreign)
    assert cli(["export", str(foreign), "--vtk"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"dem-lab export: {foreign}: no variable ") and "\n" not in err
    assert not (tmp_path / "foreign_vtk").exists()


def test_written_files_carry_the_format_version_and_older_files_still_open(sources, tmp_path):
    """docs/limits.md, "Format version": saved cells say FILE_FORMAT; a file without the attribute (written
    before it existed, or ``cell.results`` written by hand) opens when it passes every other check."""
    ds = _load(sources["walls"])
    assert ds.attrs[FORMAT_ATTR] == FILE_FORMAT == 1
    old = tmp_path / "old.nc"
    _without_attr(ds, FORMAT_ATTR).to_netcdf(old)
    a, b = TriaxialCell.restore(sources["walls"], progress=False), TriaxialCell.restore(old, progress=False)
    for c in (a, b):
        c.compress(p=25, duration=STAGE_STEPS * c.sim.dt)
    xr.testing.assert_identical(a.results, b.results)


def test_a_valid_restore_continues_bit_identically(tmp_path):
    """The checks change nothing for a valid file: a restored cell continues exactly as the original."""
    for boundary in ("walls", "periodic"):
        n = 120 if boundary == "walls" else 50
        cell = TriaxialCell(Specimen.generate(n=n, seed=3, boundary=boundary), fidelity=Fidelity.quick(),
                            progress=False)
        cell.set_adhesion(5.0)
        cell.compress(p=20, duration=1e-4)
        cell.save(tmp_path / "c.nc")
        again = TriaxialCell.restore(tmp_path / "c.nc", progress=False)
        for c in (cell, again):
            c.compress(p=30, duration=1e-4)
        xr.testing.assert_identical(cell.results, again.results)
        for name in ("pos", "vel", "omega"):
            np.testing.assert_array_equal(getattr(cell.sim, name), getattr(again.sim, name))
