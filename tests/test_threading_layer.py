"""The threading layer of the parallel step kernel is chosen and reported (``core.parallel``).

Numba picks TBB whenever ``libtbb`` is installed, and on TBB (and on ``workqueue``) the parallel
step kernel runs no faster on two threads than on one (docs/benchmarks.md, "Threading layer").
Each case runs in a fresh interpreter, since a process loads its layer once:

* importing ``dem_lab.core`` puts ``omp`` first in Numba's priority, and OpenMP is then the layer
  loaded wherever it is available; a user's own choice (``NUMBA_THREADING_LAYER_PRIORITY``) is
  left alone;
* with TBB installed (the ``tbb`` wheel, found through ``LD_LIBRARY_PATH``) plain Numba picks TBB
  and dem-lab still gets OpenMP (skipped where TBB cannot be loaded);
* on a layer the kernel does not scale on (``workqueue``, forced), ``Simulation(threads=2)``
  steps on the calling thread with the serial kernel's results, warns once per process, and the
  bench JSON and the cell's result attrs say so.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numba
import pytest

POOL = numba.config.NUMBA_NUM_THREADS


def _python(code: str, **env) -> dict:
    """Run ``code`` in a fresh interpreter (Numba's layer variables cleared, then ``env``); it prints
    one JSON object as its last line."""
    base = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_THREADING_LAYER")}
    out = subprocess.run([sys.executable, "-c", code], env={**base, **env}, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


LOADS = """
import importlib, json
def loads(layer):
    try:
        importlib.import_module("numba.np.ufunc." + layer + "pool")
        return True
    except ImportError:
        return False
"""


def test_dem_lab_puts_omp_first_and_gets_it_where_it_is_available():
    got = _python(LOADS + """
import numba, dem_lab.core as core
print(json.dumps({"priority": numba.config.THREADING_LAYER_PRIORITY, "layer": core.threading_layer(),
                  "omp": loads("omp")}))""")
    assert got["priority"][0] == "omp"
    if got["omp"]:
        assert got["layer"] == "omp"


def test_a_users_own_layer_priority_is_left_alone():
    got = _python("""
import json, numba, dem_lab.core as core
print(json.dumps({"priority": numba.config.THREADING_LAYER_PRIORITY, "layer": core.threading_layer()}))""",
                  NUMBA_THREADING_LAYER_PRIORITY="workqueue omp tbb")
    assert got == {"priority": ["workqueue", "omp", "tbb"], "layer": "workqueue"}


def test_with_tbb_installed_dem_lab_still_gets_omp():
    libs = os.path.join(sys.prefix, "lib")
    ld = os.pathsep.join(p for p in (libs, os.environ.get("LD_LIBRARY_PATH", "")) if p)
    probe = _python(LOADS + "print(json.dumps({'tbb': loads('tbb'), 'omp': loads('omp')}))", LD_LIBRARY_PATH=ld)
    if not (probe["tbb"] and probe["omp"]):
        pytest.skip(f"needs Numba's TBB and OpenMP layers loadable (here: {probe}); pip install tbb")
    plain = _python("""
import json, numba, numpy as np
from numba import njit, prange
@njit(parallel=True)
def squares(n):
    out = np.empty(n)
    for i in prange(n):
        out[i] = i * i
    return out
squares(4)
print(json.dumps({"layer": numba.threading_layer()}))""", LD_LIBRARY_PATH=ld)
    assert plain["layer"] == "tbb"  # what dem-lab users got before it chose
    ours = _python("import json, dem_lab.core as c; print(json.dumps({'layer': c.threading_layer()}))",
                   LD_LIBRARY_PATH=ld)
    assert ours["layer"] == "omp"


@pytest.mark.skipif(POOL < 2, reason="needs NUMBA_NUM_THREADS >= 2")
def test_on_a_layer_that_does_not_scale_threads_fall_back_to_the_serial_kernel_and_say_so_once():
    got = _python("""
import json, warnings
import numpy as np
from dem_lab import Fidelity, Specimen, TriaxialCell
from dem_lab.bench.machine import machine_info
from dem_lab.core import Simulation
from dem_lab.core.simulation import serial_kernel
spec = Specimen.generate(n=80, seed=2)
def sim(threads):
    s = Simulation(spec.pos, spec.radius, spec.wall_pos, p_s=5.0, threads=threads)
    s.wall_vel[:] = [0.05, -0.05, 0.05, -0.05]
    return s
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    a, b, serial = sim(2), sim(2), sim(None)
    for s in (a, b, serial):
        s.run(300)
    cell = TriaxialCell(spec, fidelity=Fidelity.quick(), progress=False, threads=2)
    cell.set_adhesion(1.0)
print(json.dumps({"warnings": [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)],
                  "serial_kernel": a.kernel() is serial_kernel, "sim_layer": a.threading_layer,
                  "same": bool(np.array_equal(a.pos, serial.pos) and np.array_equal(b.vel, serial.vel)),
                  "bench_layer": machine_info()["threading_layer"],
                  "attrs_layer": cell.results.attrs["threading_layer"]}))""", NUMBA_THREADING_LAYER="workqueue")
    assert len(got["warnings"]) == 1 and "'workqueue'" in got["warnings"][0], got["warnings"]
    assert got["serial_kernel"] and got["sim_layer"] == "serial" and got["same"]
    assert got["bench_layer"] == "workqueue" and got["attrs_layer"] == "serial"
