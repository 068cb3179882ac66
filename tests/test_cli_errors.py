"""Every command-line failure a user can cause exits 2 with one line naming the file, key or path and
the value; ``dem-lab report`` exits non-zero when it has nothing to report or cannot read a file
(docs/limits.md, "Exit codes"). Plus the readers behind them: lab CSV, manifest, ``restore``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
import xarray as xr
from dem_lab.paths import manifest as manifest_mod
from dem_lab.reports import read_lab_csv
from dem_lab.reports.labdata import LabDataError

from dem_lab.cell import Fidelity, TriaxialCell
from dem_lab.cli import main as cli
from dem_lab.specimen import Specimen

PROGRAMME = """
[programme]
name = "cli"
[specimen]
n = 80
seed = 3
[[test]]
id = "a"
figures = "6a"
stages = [{ stage = "set_adhesion", P_s_N = 5 }, { stage = "compress", p_kPa = [1, 5] }]
[[test]]
id = "b"
figures = "6a"
stages = [{ stage = "set_adhesion", P_s_N = 0 }, { stage = "compress", p_kPa = [1, 5] }]
"""
HEADER = "test_id,stage,p [kPa],q [kPa],s [kPa],e [1],eps1 [%],eps3 [%],epsv [%]"
ROW = "T1,compress,20,0,147,1.35,0.1,0.1,0.3"


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_errors")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DEM_LAB_SPECIMENS", str(d / "specimens"))
        yield d


@pytest.fixture(scope="module")
def programme(library):
    f = library / "tiny.toml"
    f.write_text(PROGRAMME)
    return f


@pytest.fixture(scope="module")
def done(programme, library):
    """A finished run directory."""
    out = library / "done"
    assert cli(["run", str(programme), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    return out


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


# -- dem-lab run / resume --------------------------------------------------------------------------------
def test_out_naming_a_file_or_under_a_file(programme, tmp_path, capsys):
    """Used to be a bare ``[Errno 17] File exists`` / a NotADirectoryError traceback."""
    f = tmp_path / "a_file"
    f.write_text("")
    assert cli(["run", str(programme), "--out", str(f), "--workers", "1"]) == 2
    assert one_line(capsys) == f"dem-lab run: {f}: exists and is not a directory"
    assert cli(["run", str(programme), "--out", str(f / "sub"), "--workers", "1"]) == 2
    assert one_line(capsys) == f"dem-lab run: {f / 'sub'}: Not a directory"


def test_unwritable_out(programme, tmp_path, capsys, monkeypatch):
    """PermissionError on --out: a one-line message naming the path (root may write anywhere, so the
    refusal is simulated at the mkdir the lock makes)."""
    target = tmp_path / "locked_out"
    real_mkdir = type(target).mkdir

    def refuse(self, *a, **k):
        if self == target:
            raise PermissionError(13, "Permission denied", str(self))
        return real_mkdir(self, *a, **k)
    monkeypatch.setattr(type(target), "mkdir", refuse)
    assert cli(["run", str(programme), "--out", str(target), "--workers", "1"]) == 2
    assert one_line(capsys) == f"dem-lab run: {target}: Permission denied"


def as_a_user_bound_by_modes(argv: list[str]) -> list[str]:
    """``argv`` run so that the directory's mode bits bind it. Root writes anywhere through
    CAP_DAC_OVERRIDE; setpriv(1) (util-linux) removes that capability from the bounding and inheritable
    sets, so the program it starts has root's identity without the override."""
    if os.geteuid() != 0:
        return argv
    setpriv = shutil.which("setpriv")
    assert setpriv, "running as root: needs setpriv (util-linux) to drop CAP_DAC_OVERRIDE"
    return [setpriv, "--inh-caps=-dac_override", "--bounding-set=-dac_override", "--", *argv]


def test_read_only_out(programme, tmp_path):
    """A real read-only directory (mode r-x, root included): ``dem-lab run`` as its own program exits 2
    with one line naming the directory it could not make, and leaves nothing behind."""
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    argv = [sys.executable, "-m", "dem_lab", "run", str(programme), "--out", str(ro / "run"), "--workers", "1"]
    proc = subprocess.run(as_a_user_bound_by_modes(argv), capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert (proc.returncode, proc.stderr.strip().splitlines()) == (
        2, [f"dem-lab run: {ro / 'run'}: Permission denied"]), proc.stderr
    assert list(ro.iterdir()) == []


def test_directory_that_becomes_unwritable_mid_run(programme, tmp_path, capsys, monkeypatch):
    """The manifest cannot be written after the first test (a directory made read-only mid-run):
    exit 2, one line naming the file, the finished test kept, and resume completes the run."""
    out = tmp_path / "run"
    save, calls = manifest_mod.Manifest.save, []

    def save_until_read_only(self):
        calls.append(1)
        if len(calls) > 4:   # create, start_run, running (a), done (a); then running (b) fails
            tmp = self.path.with_name(f"manifest.json.{os.getpid()}.tmp")
            raise PermissionError(13, "Permission denied", str(tmp))
        return save(self)
    monkeypatch.setattr(manifest_mod.Manifest, "save", save_until_read_only)
    assert cli(["run", str(programme), "--out", str(out), "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"dem-lab run: {out}/manifest.json.{os.getpid()}.tmp: Permission denied") and \
        f"dem-lab resume {out}" in last, err
    monkeypatch.setattr(manifest_mod.Manifest, "save", save)
    assert (out / "a.nc").exists()
    assert cli(["resume", str(out), "--workers", "1", "--no-progress"]) == 0


def test_non_utf8_programme(tmp_path, capsys):
    f = tmp_path / "latin1.toml"
    f.write_bytes('[programme]\nname = "K\xe4olin"\n'.encode("latin-1"))
    assert cli(["run", str(f), "--check"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"{f}: not UTF-8 text (byte 0xe4 at offset 21)" in err, err


def test_corrupt_manifest_names_the_file(done, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(done, out)
    (out / "manifest.json").write_text('{"format": ')
    assert cli(["resume", str(out), "--workers", "1"]) == 2
    assert one_line(capsys).startswith(f"dem-lab resume: {out / 'manifest.json'}: not valid JSON (")
    (out / "manifest.json").write_text('{"format": "dem-lab programme run, version 1", "tests": {}}')
    assert cli(["resume", str(out), "--workers", "1"]) == 2
    assert one_line(capsys).startswith(f"dem-lab resume: {out / 'manifest.json'}: programme must be an object")


def test_resume_refuses_a_programme_that_does_not_match_its_sha256(done, tmp_path, capsys):
    """A hand-edited programme text in manifest.json used to run."""
    out = tmp_path / "copy"
    shutil.copytree(done, out)
    m = json.loads((out / "manifest.json").read_text())
    recorded = m["programme"]["sha256"]
    m["programme"]["text"] = m["programme"]["text"].replace("p_kPa = [1, 5]", "p_kPa = [1, 50]")
    m["tests"]["a"]["status"] = "pending"
    (out / "manifest.json").write_text(json.dumps(m))
    before = (out / "a.nc").stat().st_mtime_ns
    assert cli(["resume", str(out), "--workers", "1", "--no-progress"]) == 2
    line = one_line(capsys)
    assert f"programme.text does not match programme.sha256 (recorded {recorded}, the text hashes to " in line
    assert (out / "a.nc").stat().st_mtime_ns == before


def test_specimen_command_refuses_bad_counts(capsys):
    assert cli(["specimen", "--n", "2"]) == 2
    assert one_line(capsys).startswith("dem-lab specimen: n = 2 discs: must be an integer in [80, ")
    assert cli(["specimen", "--n", "10000000"]) == 2
    assert "needs about 37.4 GiB of memory per test" in one_line(capsys)
    assert cli(["specimen", "--n", "37", "--boundary", "periodic"]) == 2
    assert "(the smallest periodic specimen is 38 discs)" in one_line(capsys)


def test_specimen_command_makes_a_periodic_specimen(capsys):
    assert cli(["specimen", "--n", "60", "--seed", "2", "--boundary", "periodic", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    spec = Specimen.paper(n=60, seed=2, boundary="periodic")
    assert out["boundary"] == "periodic" and out["box_m"] == [0.0, spec.cell[0, 0], 0.0, spec.cell[1, 1]]
    assert out["void_ratio"] == pytest.approx(0.262, abs=1e-9)


# -- dem-lab report ---------------------------------------------------------------------------------------
def test_report_with_nothing_to_report_exits_2(tmp_path, capsys):
    """An empty directory used to give exit 0 and an empty report."""
    assert cli(["report", str(tmp_path)]) == 2
    assert one_line(capsys) == f"dem-lab report: {tmp_path}: nothing to report: no readable result file (*.nc) " \
        "and no --lab file"
    assert not (tmp_path / "report").exists()


def test_report_of_unreadable_files(done, tmp_path, capsys):
    """A corrupt or foreign .nc is named on stderr: exit 2 when it is the only file, 1 beside good files."""
    only = tmp_path / "only"
    only.mkdir()
    (only / "broken.nc").write_bytes((done / "a.nc").read_bytes()[:2000])
    xr.Dataset({"x": ("i", [1.0, 2.0])}).to_netcdf(only / "foreign.nc")
    assert cli(["report", str(only)]) == 2
    err = capsys.readouterr().err
    assert f"{only / 'broken.nc'}: not a readable result file (OSError" in err
    assert f"{only / 'foreign.nc'}: not a readable result file (no variable" in err and "nothing to report" in err
    mixed = tmp_path / "mixed"
    shutil.copytree(done, mixed)
    shutil.copy(only / "broken.nc", mixed / "broken.nc")
    assert cli(["report", str(mixed)]) == 1
    err = capsys.readouterr().err
    assert err.strip() == f"dem-lab report: {mixed / 'broken.nc'}: " + err.strip().split(": ", 2)[2]
    assert (mixed / "report" / "index.html").exists()


def test_report_of_a_good_directory_exits_0(done, capsys):
    """The files docs/reports.md names: the page (its path printed), the figures PDF and the claims."""
    assert cli(["report", str(done)]) == 0
    out = done / "report"
    assert capsys.readouterr().out.strip() == str(out / "index.html")
    assert "<html" in (out / "index.html").read_text() and (out / "figures.pdf").read_bytes()[:5] == b"%PDF-"
    claims = json.loads((out / "claims.json").read_text())
    assert set(claims["dem"]) == {c["id"] for c in claims["claims"]} and claims["claims"]
    assert all("verdict" in v for v in claims["dem"].values())


# -- lab CSV ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, words", [
    (HEADER + ",e [-]\n" + ROW + ",1.20\n", "row 1, column 'e [-]': duplicate column: 'e [1]' is the same quantity"),
    (HEADER.replace("test_id", "stage,test_id", 1) + "\n", "row 1, column 'stage': duplicate column"),
    (HEADER + "\n" + ROW + ",5\n", "row 2, column 'field 10': row has 10 fields, header has 9"),
    (HEADER + "\n" + ROW + "\n" + ROW + ",,\n", "row 3, column 'field 10': row has 11 fields, header has 9"),
])
def test_lab_csv_refuses_duplicate_columns_and_long_rows(tmp_path, text, words):
    """A repeated column used to overwrite the first silently; a longer row was accepted."""
    f = tmp_path / "lab.csv"
    f.write_text(text)
    with pytest.raises(LabDataError, match="lab.csv: " + words.replace("[", r"\[").replace("]", r"\]")
                       .replace("(", r"\(").replace(")", r"\)")):
        read_lab_csv(f)


def test_lab_csv_that_is_not_utf8_or_not_csv(tmp_path, capsys):
    f = tmp_path / "latin1.csv"
    f.write_bytes((HEADER + "\n" + ROW.replace("T1", "Tä") + "\n").encode("latin-1"))
    with pytest.raises(LabDataError, match=r"latin1.csv: not UTF-8 text \(invalid continuation byte at byte offset"):
        read_lab_csv(f)
    g = tmp_path / "nul.csv"
    g.write_text(HEADER + "\n" + ROW.replace("T1", "T\0") + "\n")
    try:
        read_lab_csv(g)   # a NUL inside a field is only text to the csv module of some Pythons
    except LabDataError as exc:
        assert "nul.csv" in str(exc)
    assert cli(["report", str(tmp_path), "--lab", str(f)]) == 2
    assert "latin1.csv: not UTF-8 text" in one_line(capsys)


# -- restore ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def saved(library):
    cell = TriaxialCell(Specimen.generate(n=80, seed=0), fidelity=Fidelity.quick(), progress=False)
    cell.set_adhesion(5.0)
    path = library / "cell.nc"
    cell.save(path)
    return path


def test_restore_of_a_truncated_file_names_it(saved, tmp_path):
    """Used to be a bare ``OSError: NetCDF: HDF error``."""
    bad = tmp_path / "truncated.nc"
    bad.write_bytes(saved.read_bytes()[: saved.stat().st_size // 2])
    with pytest.raises(ValueError, match=rf"{bad}: cannot read a saved cell: OSError"):
        TriaxialCell.restore(bad)
    with pytest.raises(ValueError, match=rf"{tmp_path / 'missing.nc'}: cannot read a saved cell"):
        TriaxialCell.restore(tmp_path / "missing.nc")


def test_restore_of_a_file_missing_a_variable_names_it(saved, tmp_path):
    """Used to be a ``KeyError``."""
    with xr.open_dataset(saved) as ds:
        partial = ds.load().drop_vars("state_omega")
    bad = tmp_path / "partial.nc"
    partial.to_netcdf(bad)
    with pytest.raises(ValueError, match=rf"{bad}: not a complete saved cell: no variable state_omega"):
        TriaxialCell.restore(bad)


# -- --dask, --out and edited manifests (each used to be a traceback or a silent default) --------------
BAD_DASK = [("not an address", "empty or with spaces"), ("", "empty or with spaces"),
            ("foo://1.2.3.4:5", "unknown address scheme 'foo'"), ("tcp://host", "a host and a port"),
            ("tcp://h:0", "a host and a port"), ("tcp://:8786", "a host and a port")]


@pytest.fixture
def no_network(monkeypatch):
    """Fail the test if a Dask client or cluster is started."""
    pytest.importorskip("distributed")
    import distributed

    def refuse(*a, **k):
        raise AssertionError("a Dask connection was tried")
    monkeypatch.setattr(distributed, "Client", refuse)
    monkeypatch.setattr(distributed, "LocalCluster", refuse)


@pytest.mark.parametrize("address, words", BAD_DASK)
def test_run_refuses_a_bad_dask_address(programme, tmp_path, capsys, no_network, address, words):
    out = tmp_path / "run"
    assert cli(["run", str(programme), "--out", str(out), "--dask", address]) == 2
    line = one_line(capsys)
    assert line.startswith(f"dem-lab run: --dask {address!r}: ") and words in line, line
    assert not out.exists()


@pytest.mark.parametrize("address, words", BAD_DASK)
def test_resume_refuses_a_bad_dask_address(done, capsys, no_network, address, words):
    before = (done / "manifest.json").read_text()
    assert cli(["resume", str(done), "--dask", address]) == 2
    line = one_line(capsys)
    assert line.startswith(f"dem-lab resume: --dask {address!r}: ") and words in line, line
    assert (done / "manifest.json").read_text() == before


def test_good_dask_addresses_pass_the_check():
    pytest.importorskip("distributed")
    from dem_lab.paths.cli_run import dask_address_problem
    for address in ("local", "tcp://10.0.0.5:8786", "10.0.0.5:8786", "tls://sched.example:8786",
                    "tcp://[::1]:8786", "inproc://x"):
        assert dask_address_problem(address) is None, address


def test_run_refuses_an_empty_out(programme, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli(["run", str(programme), "--out", "", "--workers", "1"]) == 2
    assert one_line(capsys).startswith("dem-lab run: --out '': an empty directory name")
    assert not (tmp_path / "runs").exists()


def test_resume_names_the_manifest_when_its_programme_text_was_edited_with_its_sha256(done, tmp_path, capsys):
    """The edited text is not a valid programme: the error used to be a ProgrammeError naming only
    the original programme file."""
    import hashlib
    out = tmp_path / "copy"
    shutil.copytree(done, out)
    m = json.loads((out / "manifest.json").read_text())
    m["programme"]["text"] = m["programme"]["text"].replace("p_kPa = [1, 5]", "p_kPa = [1, -5]")
    m["programme"]["sha256"] = hashlib.sha256(m["programme"]["text"].encode()).hexdigest()
    (out / "manifest.json").write_text(json.dumps(m))
    assert cli(["resume", str(out), "--workers", "1", "--no-progress"]) == 2
    line = one_line(capsys)
    assert line.startswith(f"dem-lab resume: {out / 'manifest.json'}: programme.text (started from "), line
    assert "p_kPa[1] = -5: must be a number in (0, 100000] kPa" in line and "the manifest was edited" in line


def test_disk_full_names_the_manifest_and_leaves_no_partial_file(programme, tmp_path, capsys, monkeypatch):
    """A full disk while the manifest is written (simulated: the write makes the temporary file, then
    fails with ENOSPC, as a real write does): one line naming manifest.json, no 0-byte
    ``manifest.json.<pid>.tmp`` left, and resume completes the run once there is space."""
    import errno
    import pathlib
    out = tmp_path / "run"
    real_write, calls = pathlib.Path.write_text, []

    def full_disk(self, *a, **k):
        if self.name.startswith("manifest.json.") and self.name.endswith(".tmp"):
            calls.append(1)
            if len(calls) > 4:   # create, start_run, running (a), done (a); then running (b) fails
                self.touch()
                raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(self, *a, **k)
    monkeypatch.setattr(pathlib.Path, "write_text", full_disk)
    assert cli(["run", str(programme), "--out", str(out), "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"dem-lab run: {out / 'manifest.json'}: No space left on device") and \
        f"dem-lab resume {out}" in last, err
    assert sorted(p.name for p in out.iterdir() if p.name.endswith(".tmp")) == []
    monkeypatch.setattr(pathlib.Path, "write_text", real_write)
    assert (out / "a.nc").exists()
    assert cli(["resume", str(out), "--workers", "1", "--no-progress"]) == 0


@pytest.mark.parametrize("column, value, words", [
    ("p [kPa]", "-20", "-20 is -20 kPa: not physically plausible; must be a number in [0, 100000] kPa"),
    ("p [kPa]", "2e5", "2e5 is 200000 kPa: not physically plausible"),
    ("q [kPa]", "-2e5", "-2e5 is -200000 kPa: not physically plausible"),
    ("s [kPa]", "-1", "-1 is -1 kPa: not physically plausible; must be a number in [0, 1e+06] kPa"),
    ("e [1]", "1e308", "1e308 is 1e+308 as a fraction: not physically plausible; must be a number in (0, 10]"),
    ("e [1]", "0", "0 is 0 as a fraction: not physically plausible"),
    ("eps1 [%]", "250", "250 is 2.5 as a fraction: not physically plausible; must be a number in [-1, 1]"),
    ("epsv [%]", "-101", "-101 is -1.01 as a fraction: not physically plausible"),
])
def test_lab_csv_refuses_physically_implausible_values(tmp_path, column, value, words):
    """p = -20 kPa, e = 1e308 and eps1 = 250 % used to be read as measurements."""
    cells = dict(zip(HEADER.split(","), ROW.split(","), strict=True))
    cells[column] = value
    f = tmp_path / "lab.csv"
    f.write_text(HEADER + "\n" + ROW + "\n" + ",".join(cells.values()) + "\n")
    with pytest.raises(LabDataError) as err:
        read_lab_csv(f)
    assert str(err.value).startswith(f"{f}: row 3, column '{column}': {words}"), err.value


def test_lab_csv_accepts_the_ends_of_its_plausible_ranges(tmp_path):
    f = tmp_path / "lab.csv"
    f.write_text(HEADER + "\nT1,compress,0,-100000,0,10,-100,100,-100\nT1,compress,1e5,1e5,1e6,0.01,0,0,100\n")
    (t,) = read_lab_csv(f)
    assert list(t.rec["e"]) == [10.0, 0.01] and list(t.rec["eps1"]) == [-1.0, 0.0]


def test_programme_with_a_byte_order_mark_is_read_without_it(programme, tmp_path, capsys):
    """A UTF-8 BOM used to be refused as 'Invalid statement' without saying why; it is dropped."""
    from dem_lab.paths import load_programme
    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf" + programme.read_bytes())
    assert cli(["run", str(f), "--check"]) == 0
    assert "a: figures 6a" in capsys.readouterr().out
    prog = load_programme(f)
    assert prog.text == programme.read_text() and [t.test_id for t in prog.tests] == ["a", "b"]


def test_check_into_a_closed_pipe_exits_quietly(programme):
    """``dem-lab run --check | head -1`` used to print '[Errno 32] Broken pipe' and exit 2."""
    many = programme.read_text() + "".join(
        f'[[test]]\nid = "t{k}"\nfigures = "6a"\nstages = [{{ stage = "compress", p_kPa = 5 }}]\n' for k in range(3000))
    f = programme.parent / "many.toml"
    f.write_text(many)
    proc = subprocess.run(f"{sys.executable} -m dem_lab run {f} --check | head -1; echo rc=${{PIPESTATUS[0]}}",
                          shell=True, executable="/bin/bash", capture_output=True, text=True, timeout=300)
    assert proc.stderr == "", proc.stderr
    out = proc.stdout.strip().splitlines()
    assert len(out) == 2 and out[0].startswith(f"{f}: scale quick: 3002 tests"), proc.stdout
    assert out[1] in ("rc=0", "rc=141"), proc.stdout


@pytest.mark.parametrize("change, words", [
    (('figures = "6a"', 'figures = "6a"\npath = "constant_p"'),
     "test[0].path = 'constant_p': the stages give isotropic"),
    (('id = "a"', f'id = "{"a" * 300}"'), "a test id is a file name of 300 characters; its length must be an "
                                          "integer in [1, 200] characters"),
    (('id = "a"', 'id = "a/b"'), "test[0].id = 'a/b': a test id is a file name"),
])
def test_check_refuses_a_programme_that_would_misbehave_when_run(programme, tmp_path, capsys, change, words):
    """A stated path the stages do not follow, and ids that cannot name a file, used to pass --check."""
    f = tmp_path / "bad.toml"
    f.write_text(programme.read_text().replace(*change, 1))
    assert cli(["run", str(f), "--check"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"{f}: " in err and words in err, err
