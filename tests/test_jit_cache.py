"""Numba's on-disk cache: kernels compiled in one process are loaded, not compiled, by the next.

Runs the kernels of each entry point (step, specimen generation, batch, measurements) in two
subprocesses sharing a fresh ``NUMBA_CACHE_DIR``: the first compiles and writes the cache, the
second must load it (its first ``Simulation.run`` at least 5x faster than the compile: measured
12-14 s against 0.15-0.25 s on 2026-12-14, 2-core Intel Xeon KVM) and give bit-identical results.
"""

from __future__ import annotations

import os
import subprocess
import sys

SCRIPT = """
import time
import numpy as np
from dem_lab.core import Simulation, measure
from dem_lab.core.batch import step_batch
from dem_lab.core.walls import WALL_AXIS, WALL_SIDE
from dem_lab.specimen import Specimen

pair = Simulation([[0.0, 0.0], [4.99e-3, 0.0]], [2.5e-3, 2.5e-3], [-0.1, 0.1, -0.1, 0.1])
t0 = time.perf_counter()
pair.run(1)
first_call = time.perf_counter() - t0
spec = Specimen.generate(n=150, seed=1)
sim = Simulation(spec.pos, spec.radius, spec.wall_pos, p_s=5.0)
sim.run(300)
other = Simulation(spec.pos, spec.radius, spec.wall_pos, threads=1)
assert step_batch([sim, other], [200, 200]) == [None, None]
c = sim.contacts
net = measure.contact_network(sim.pos, sim.radius, c.pair_i, c.pair_j, c.pair_fn, c.pair_ft, int(c.n_pairs[0]),
                              c.wall_fn, c.wall_ft, WALL_AXIS, WALL_SIDE, sim.wall_pos, sim.pair_law(), 18)
print(repr(float(pair.vel[0, 0])), repr(float(np.sum(sim.pos))), repr(float(np.sum(other.vel))),
      repr(float(np.sum(net[0]))), net[6])
print(first_call)
"""


def test_kernels_load_from_the_disk_cache_in_a_new_process(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), DEM_LAB_SPECIMENS=str(tmp_path / "lib"))
    runs = [subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
            for _ in range(2)]
    for k, r in enumerate(runs):
        assert r.returncode == 0, f"run {k + 1} (cache {'load' if k else 'write'}) failed: {r.returncode}\n{r.stderr}"
    (result_1, compile_s), (result_2, load_s) = (r.stdout.splitlines() for r in runs)
    assert any((tmp_path / "numba").rglob("*.nbc")), "nothing was cached"
    assert result_1 == result_2
    assert float(load_s) < float(compile_s) / 5, f"first call {load_s} s from the cache, {compile_s} s compiling"
