"""The compiled servo loop (``core.servo_loop``) against the Python stage loop it replaces.

Scene: the same stages on two cells of the same specimen, one with ``StageLoop.compiled_loop`` on, one
with the Python loop (the reference): P_s = 5 N, compress to 20 kPa to equilibrium, load to 60/30 kPa,
compress to 40 kPa held for 0.2 ms, wet in two increments to equilibrium; constant-rate ramps; periodic (100 discs) and
between walls (80 discs), with records every 500 steps (several inside each stage), an every-n-steps hook
and an on-record hook. Also: a contact table too small at the start (the kernel's overflow goes back to
Python, which grows the table), the step cap, two disc ranges (threads), and two cells driven together.

Tolerance: none. Every record variable, the final state arrays and scalars, the end reasons and the
hooks' calls must be exactly equal (``np.array_equal``): the compiled loop computes what the Python loop
computes, in its order of operations.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from dem_lab import Fidelity, Specimen, TriaxialCell
from dem_lab.cell.batch import drive_batch
from dem_lab.cell.stage_loop import StageError, StageLoop
from dem_lab.core import servo_loop as sl
from dem_lab.core import threads
from dem_lab.core.state import ContactTable

FIDELITY = Fidelity.quick(stress_tol=0.02, unbalanced_tol=0.02, mass_scale=8.0, inertial_number=5e-3,
                          record_interval=500)


@pytest.fixture(scope="module", params=["periodic", "walls"])
def specimen(request):
    return Specimen.generate(n=100 if request.param == "periodic" else 80, seed=3, boundary=request.param)


class Counting:
    """Counts the compiled loop's calls (so that a test knows which loop ran) and names the threads
    they ran on."""

    def __init__(self, monkeypatch):
        self.calls = 0
        self.threads = set()
        run = sl.ServoLoop.run

        def counted(loop):
            self.calls += 1
            self.threads.add(threading.current_thread().name)
            return run(loop)
        monkeypatch.setattr(sl.ServoLoop, "run", counted)


def make(specimen, compiled, monkeypatch, fidelity=FIDELITY, **kw):
    cell = TriaxialCell(specimen, fidelity=fidelity, progress=False, **kw)
    monkeypatch.setattr(cell, "compiled_loop", compiled)
    return cell


def programme(cell):
    cell.set_adhesion(5.0)
    cell.compress(p=20)
    cell.load(sigma1=60, sigma3=30)
    cell.compress(p=40, duration=2e-4)
    cell.wet(increments=2)


def assert_same(a, b):
    ra, rb = a.results, b.results
    assert list(ra.data_vars) == list(rb.data_vars)
    for name in ra.data_vars:
        x, y = ra[name].values, rb[name].values
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name
    sa, sb = a.sim.state_dict(), b.sim.state_dict()
    assert sa.keys() == sb.keys()
    for name in sa:
        x = np.asarray(sa[name])
        assert np.array_equal(x, sb[name], equal_nan=x.dtype.kind == "f"), name
    assert a.servo.v_integral == b.servo.v_integral


def test_pairwise_sum_is_numpys_sum():
    rng = np.random.default_rng(1)
    for n in [*range(0, 300), 1000, 2049, 5003, 70001]:
        x = rng.exponential(1.0, n) * (rng.random(n) < 0.7)  # zeros as in the pair table
        assert sl.pairwise_sum(x, 0, n) == float(x.sum()), n
        # and a plain sequential sum does differ somewhere (the test can tell the orders apart)
    y = rng.exponential(1.0, 5003)
    assert sum(y.tolist()) != float(y.sum())


def test_compiled_loop_is_bit_identical_to_the_python_loop(specimen, monkeypatch):
    counting = Counting(monkeypatch)
    calls = {True: [], False: []}
    cells = {}
    for compiled in (False, True):
        def every(view, log=calls[compiled]):
            log.append(("every", view.step, view.time, view.positions.tobytes()))

        def on_record(view, log=calls[compiled]):
            log.append(("record", view.step, view.record))
        cells[compiled] = make(specimen, compiled, monkeypatch, every_n_steps=(200, every), on_record=on_record)
        before = counting.calls
        programme(cells[compiled])
        assert (counting.calls > before) == compiled  # the loop named ran
    assert_same(cells[False], cells[True])
    assert calls[True] == calls[False] and len(calls[True]) > 12
    reasons = list(cells[True].results["end_reason"].values)
    assert "equilibrium" in reasons and "duration" in reasons


def test_without_hooks_the_loop_returns_only_to_record(specimen, monkeypatch):
    counting = Counting(monkeypatch)
    cells = {c: make(specimen, c, monkeypatch) for c in (False, True)}
    for cell in cells.values():
        cell.set_adhesion(5.0)
        cell.compress(p=20)
    assert_same(cells[False], cells[True])
    steps = cells[True].sim.step_count
    # one call per record due (500 steps) and one that ends the stage, not one per 20-step interval
    assert counting.calls <= steps // FIDELITY.record_interval + 2 < steps // FIDELITY.servo_interval


def test_overflowing_contact_table_grows_as_on_the_python_loop(specimen, monkeypatch):
    cells = {}
    for compiled in (False, True):
        cell = make(specimen, compiled, monkeypatch)
        cell.sim.contacts = ContactTable(specimen.n, capacity=16)
        cell.sim.needs_build = True
        cell.compress(p=20)
        assert cell.sim.contacts.capacity > 16
        cells[compiled] = cell
    assert_same(cells[False], cells[True])


def test_step_cap_fails_alike(specimen, monkeypatch):
    fid = Fidelity.quick(record_interval=500, max_stage_steps=1000, stress_tol=1e-6)
    errors, cells = {}, {}
    for compiled in (False, True):
        cell = make(specimen, compiled, monkeypatch, fidelity=fid)
        with pytest.raises(StageError, match="did not reach its target within 1000 steps") as info:
            cell.compress(p=20)
        errors[compiled], cells[compiled] = str(info.value), cell
    assert errors[False] == errors[True]
    assert list(cells[True].results["end_reason"].values)[-1] == "step_limit"
    assert_same(cells[False], cells[True])


def test_two_disc_ranges_give_the_serial_bits(specimen, monkeypatch):
    serial = make(specimen, False, monkeypatch)
    threaded = make(specimen, True, monkeypatch, threads=2)
    threaded.sim.adapt_threads = False  # always the parallel kernel on two ranges
    if threaded.sim.threading_layer == "serial":
        pytest.skip("no threading layer the parallel kernel runs on")
    for cell in (serial, threaded):
        cell.compress(p=20)
    assert_same(serial, threaded)


@pytest.mark.parametrize("n_threads", [1, 2])
def test_cells_driven_together_as_alone(specimen, monkeypatch, n_threads):
    """Two cells through ``drive_batch``: each cell's loop stops on its own criterion (the second one
    has another target), on one thread or on two pooled threads at once, with the bits of each alone."""
    alone = [make(specimen, False, monkeypatch) for _ in range(2)]
    for cell, s1 in zip(alone, (30, 45), strict=True):
        cell.compress(p=20)
        cell.load(sigma1=s1, sigma3=20)
    counting = Counting(monkeypatch)
    pair = [make(specimen, True, monkeypatch) for _ in range(2)]
    with threads(n_threads):
        assert drive_batch(pair, [c.stage_steps("compress", p=20) for c in pair]) == [None, None]
        loads = [c.stage_steps("load", sigma1=s1, sigma3=20) for c, s1 in zip(pair, (30, 45), strict=True)]
        assert drive_batch(pair, loads) == [None, None]
    for a, b in zip(alone, pair, strict=True):
        assert_same(a, b)
    assert alone[0].sim.step_count != alone[1].sim.step_count  # they stopped apart
    assert any(name.startswith("dem-lab-batch") for name in counting.threads) == (n_threads > 1)


def test_constant_rate_compression_is_bit_identical_to_the_python_loop(specimen, monkeypatch):
    """A constant-rate ramp through 5 and 20 kPa (ended by the running mean of the mean stress, records
    inside it), a hold, a ramp after the hold: on the compiled loop, with the Python loop's bits."""
    counting = Counting(monkeypatch)
    cells = {}
    for compiled in (False, True):
        cell = make(specimen, compiled, monkeypatch)
        before = counting.calls
        cell.set_adhesion(5.0)
        cell.compress(p=5, inertial_number=5e-3)
        cell.compress(p=20, inertial_number=5e-3)
        assert (counting.calls > before) == compiled
        cell.compress(p=20)
        cell.compress(p=40, inertial_number=5e-3)
        cells[compiled] = cell
    assert_same(cells[False], cells[True])
    reasons = list(cells[True].results["end_reason"].values)
    assert reasons.count("stress") == 3 and "equilibrium" in reasons
    assert len(cells[True].results["step"]) > 6  # records inside the ramps, not only at their ends


def test_the_ramps_window_is_the_running_mean_of_the_python_loop():
    """``rate_stop`` against ``cell.servo.RunningMean`` on the same readings, window carried across calls."""
    from dem_lab.cell.servo import RunningMean

    rng = np.random.default_rng(4)
    w, p = 5, 10.0
    ctl_f, ctl_i = (p,) * (sl.RATE + 1), np.array([20, 0, 0, 0, 0, sl.MODE_RATE, w])
    state, counts = np.zeros(sl.WINDOW0 + w), np.zeros(5, dtype=np.int64)
    ref = RunningMean(w)
    for k in range(200):
        s1, s3 = rng.normal(p, 3.0, 2)
        code = sl.rate_stop(ctl_f, ctl_i, state, counts, s1, s3)
        assert code == (sl.STRESS_REACHED if ref.add(0.5 * sum((s1, s3))) >= p else 0), k
    assert sl.REASONS[sl.STRESS_REACHED] == "stress"
    assert counts[sl.FILLED] == 200


def test_stages_the_compiled_loop_does_not_run_stay_on_the_python_loop(specimen, monkeypatch):
    counting = Counting(monkeypatch)
    cell = make(specimen, True, monkeypatch)
    cell.compress(p=20, inertial_number=1e-3)   # constant rate: compiled
    calls = counting.calls
    cell.shear("constant_p", axial_strain=0.001, strain_rate=0.5)
    assert counting.calls == calls > 0
    assert StageLoop.compiled_loop  # on by default


def test_a_dem_failure_inside_the_loop_ends_the_stage_alike(specimen, monkeypatch):
    messages, cells = {}, {}
    for compiled in (False, True):
        cell = make(specimen, compiled, monkeypatch)
        cell.compress(p=20)
        cell.sim.vel[3] = np.nan  # the next step finds a non-finite state
        with pytest.raises(StageError, match="failed at step") as info:
            cell.load(sigma1=30, sigma3=20)
        messages[compiled], cells[compiled] = str(info.value), cell
    assert messages[False] == messages[True] and "disc 3" in messages[True]
    assert not np.isfinite(cells[True].sim.vel).all()
    assert_same(cells[False], cells[True])
