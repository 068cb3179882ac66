"""Fault tests of ``dem-lab run`` / ``resume`` as real processes (docs/limits.md, "Interrupting a run").

* SIGKILL of the scheduling process leaves no process behind (pool workers die with it) and a
  directory that ``dem-lab resume`` completes to the files of an uninterrupted run;
* SIGTERM ends a run within a bound at 1 and 2 workers, repeatedly, with exit code 130, nothing
  ``running`` in the manifest, every finished test's file on disk and no "leaked semaphore"
  warning from multiprocessing's resource tracker;
* ``run`` and ``resume`` on one directory exclude each other (an OS file lock);
* a signal that arrives while a checkpoint is being written does not cut the write: the run stops
  after it, at the next DEM step call (the cause of the hang of ``--workers 1``).

Tiny specimens (80 discs) and short stages; every wait has a generous but finite timeout.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import xarray as xr
from dem_lab.paths import load_programme, resume_programme, run_programme

from dem_lab.cell import TriaxialCell
from dem_lab.cli import main as cli

PROGRAMME = """
[programme]
name = "faults"
[specimen]
n = 80
seed = 2
[fidelity]
record_interval_steps = 1000
[[test]]
id = "iso{P_s}"
figures = "6a"
stages = [{ stage = "set_adhesion", P_s_N = "{P_s}" }, { stage = "compress", p_kPa = [1, 5, 20, 50] }]
[test.sweep]
P_s = [0, 5, 10, 20]
"""
TESTS = ("iso0", "iso5", "iso10", "iso20")
STOP_BOUND_S = 20.0   # from the signal to the exit of dem-lab; about 1 s measured (docs/limits.md)
GONE_BOUND_S = 20.0   # from the end of dem-lab to the end of its last child process


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """Environment of the dem-lab processes: a private specimen library."""
    d = tmp_path_factory.mktemp("faults")
    e = dict(os.environ, DEM_LAB_SPECIMENS=str(d / "specimens"))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DEM_LAB_SPECIMENS", e["DEM_LAB_SPECIMENS"])
        yield e


@pytest.fixture(scope="module")
def programme(env, tmp_path_factory):
    f = tmp_path_factory.mktemp("prog") / "faults.toml"
    f.write_text(PROGRAMME)
    return f


@pytest.fixture(scope="module")
def reference(programme):
    """The uninterrupted serial run, in this process."""
    out = programme.parent / "reference"
    run_programme(load_programme(programme), out, workers=1, progress=False)
    return out


def start(args, env):
    """``dem-lab ARGS`` as a process; its stderr goes to a file (a pipe nobody reads could fill up)."""
    err = tempfile.TemporaryFile()
    proc = subprocess.Popen([sys.executable, "-m", "dem_lab", *args, "--no-progress"], env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err)
    proc.err = err
    return proc


def stderr_of(proc) -> str:
    proc.err.seek(0)
    return proc.err.read().decode(errors="replace")


def wait_until(condition, timeout: float, proc=None, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"dem-lab ended (rc {proc.returncode}) before {what}: {stderr_of(proc)}")
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def checkpoint_written(out: Path):
    return lambda: (out / "checkpoints").is_dir() and any((out / "checkpoints").glob("*.nc"))


def _stat(pid: int):
    """``(state, ppid)`` of a live process (from /proc), or None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = text[text.rindex(")") + 2:].split()
    return fields[0], int(fields[1])


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid``."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            st = _stat(int(d.name))
            if st is not None:
                children.setdefault(st[1], []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def alive(pids) -> set[int]:
    """The processes of ``pids`` still running (a zombie waiting for its parent has ended)."""
    return {p for p in pids if (st := _stat(p)) is not None and st[0] != "Z"}


def statuses(out: Path) -> dict:
    return {k: v["status"] for k, v in json.loads((out / "manifest.json").read_text())["tests"].items()}


def assert_same_results(a_dir: Path, b_dir: Path) -> None:
    for t in TESTS:
        with xr.open_dataset(a_dir / f"{t}.nc") as a, xr.open_dataset(b_dir / f"{t}.nc") as b:
            assert set(a.data_vars) == set(b.data_vars)
            for v in a.data_vars:
                xr.testing.assert_identical(a[v], b[v])


needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")


@needs_proc
def test_sigkill_of_the_run_leaves_no_process_and_a_resumable_directory(programme, reference, env, tmp_path):
    out = tmp_path / "run"
    proc = start(["run", str(programme), "--out", str(out), "--workers", "2"], env)
    wait_until(checkpoint_written(out), 180, proc, "the first checkpoint")
    wait_until(lambda: len(descendants(proc.pid)) >= 2, 60, proc, "two worker processes")
    family = descendants(proc.pid)
    proc.kill()
    proc.wait(30)
    deadline = time.monotonic() + GONE_BOUND_S
    while alive(family) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(family), f"processes outlived the killed run: {sorted(alive(family))}"
    assert set(statuses(out).values()) <= {"pending", "running", "done"}
    resume_programme(out, progress=False)   # the lock died with the run: resume is not refused
    assert set(statuses(out).values()) == {"done"}
    assert_same_results(reference, out)


@needs_proc
@pytest.mark.parametrize("workers, delay, sig", [(1, 0.0, signal.SIGTERM), (1, 0.6, signal.SIGTERM),
                                                (2, 0.0, signal.SIGTERM), (2, 0.6, signal.SIGTERM),
                                                (2, 0.3, signal.SIGINT)])
def test_sigterm_ends_the_run_within_a_bound(programme, env, tmp_path, workers, delay, sig):
    """Repeated at two moments per worker count: at the first checkpoint and a little after; and
    Ctrl-C (SIGINT) once."""
    out = tmp_path / "run"
    proc = start(["run", str(programme), "--out", str(out), "--workers", str(workers)], env)
    wait_until(checkpoint_written(out), 180, proc, "the first checkpoint")
    time.sleep(delay)
    family = descendants(proc.pid)
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        rc = proc.wait(STOP_BOUND_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"dem-lab run --workers {workers} still running {STOP_BOUND_S} s after {sig.name}")
    stopped = time.monotonic() - t0
    err = stderr_of(proc)
    if rc == 0:   # the run ended on its own before the signal was handled
        assert set(statuses(out).values()) == {"done"}
        return
    assert rc == 130, err
    assert "dem-lab resume" in err and "Traceback" not in err, err
    deadline = time.monotonic() + GONE_BOUND_S
    while alive(family) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(family), f"processes outlived the run: {sorted(alive(family))}"
    # the resource tracker (one of the family, now gone) has written its warnings: none
    assert "leaked semaphore" not in stderr_of(proc), stderr_of(proc)
    status = statuses(out)
    assert "running" not in status.values() and "pending" in status.values()
    for t, s in status.items():
        assert (out / f"{t}.nc").exists() == (s == "done")
    assert stopped < STOP_BOUND_S


def test_run_and_resume_of_one_directory_exclude_each_other(programme, env, tmp_path, capsys):
    out = tmp_path / "run"
    proc = start(["run", str(programme), "--out", str(out), "--workers", "1"], env)
    try:
        wait_until(lambda: (out / "manifest.json").exists(), 180, proc, "the manifest")
        assert cli(["resume", str(out), "--workers", "1", "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert f"{out}: in use by another dem-lab run or resume (pid {proc.pid})" in err, err
        assert len(err.strip().splitlines()) == 1
        assert cli(["run", str(programme), "--out", str(out), "--no-progress"]) == 2
        assert "in use by another dem-lab run or resume" in capsys.readouterr().err
    finally:
        proc.kill()
        proc.wait(30)
    # and the other way round: a resume holds the lock that a run then finds taken
    from dem_lab.paths.lock import locked

    with locked(out):
        assert cli(["run", str(programme), "--out", str(out), "--no-progress"]) == 2
        assert "in use" in capsys.readouterr().err
    assert cli(["resume", str(out), "--workers", "1", "--no-progress"]) == 0   # released on exit


def test_a_signal_during_a_checkpoint_write_stops_after_the_write(programme, reference, tmp_path, monkeypatch):
    """SIGTERM delivered while ``TriaxialCell.save`` writes a checkpoint (serial run): the write
    completes (no ``.tmp`` left, the checkpoint restores), the run stops at the next DEM step call
    with ``Interrupted`` (exit code 130 on the command line) and resumes to identical files."""
    out = tmp_path / "run"
    save = TriaxialCell.save
    sent = []

    def save_with_signal(self, path):
        if Path(path).parent.name == "checkpoints" and not sent:
            sent.append(path)
            os.kill(os.getpid(), signal.SIGTERM)   # handled inside the netCDF write below
        return save(self, path)
    monkeypatch.setattr(TriaxialCell, "save", save_with_signal)
    with pytest.raises(KeyboardInterrupt):   # dem_lab.paths.runner.Interrupted
        run_programme(load_programme(programme), out, workers=1, progress=False)
    assert sent
    ckpts = out / "checkpoints"
    assert not list(ckpts.glob("*.tmp")) and not list(out.glob("*.tmp"))
    restored = TriaxialCell.restore(sent[0], progress=False)
    assert restored.stage_index >= 0
    assert set(statuses(out).values()) <= {"pending", "done"}
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL   # the run's handler is removed
    monkeypatch.setattr(TriaxialCell, "save", save)
    resume_programme(out, progress=False)
    assert_same_results(reference, out)


def test_a_stop_halts_the_workers_before_it_settles_the_tests_in_flight(tmp_path):
    """A worker may still finish its result file while the run stops: the scheduler ends the workers
    first, then settles each test in flight from what is on disk, so a file written during the stop
    is ``done``, never a ``pending`` test with a result beside it (which resume would run again)."""
    import concurrent.futures as cf
    from types import SimpleNamespace

    from dem_lab.paths import backends
    from dem_lab.paths.hygiene import Interrupted

    class Manifest:
        directory = tmp_path
        tests = {"a": {"file": "a.nc", "stages": 2}}

        def __init__(self):
            self.status = {}

        def set(self, tid, status, **info):
            self.status[tid] = status

    manifest, never_done = Manifest(), cf.Future()
    calls = iter([None, Interrupted("SIGTERM")])

    def check():
        exc = next(calls)
        if exc is not None:
            raise exc

    def halt():  # the worker completes its atomic write while it is being stopped
        (tmp_path / "a.nc").write_bytes(b"result")

    prog = SimpleNamespace(task=lambda t, d: t)
    bars = SimpleNamespace(finish=lambda r: None)
    with pytest.raises(Interrupted):
        backends._schedule(manifest, prog, [SimpleNamespace(test_id="a")], None, 1, lambda task: never_done,
                           lambda: None, bars, check, halt=halt)
    assert manifest.status["a"] == "done"
