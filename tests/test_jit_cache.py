"""Numba's on-disk cache: kernels compiled in one process are loaded, not compiled, by the next,
and compiled again after an edit of any core module (``core.jit.CACHE_DIR``).

Runs the kernels of each entry point (step, specimen generation, batch, measurements) in two
subprocesses sharing a fresh ``NUMBA_CACHE_DIR``: the first compiles and writes the cache, the
second must load it (its first ``Simulation.run`` at least 5x faster than the compile: measured
12-14 s against 0.15-0.25 s on 2026-12-14, 2-core Intel Xeon KVM) and give bit-identical results.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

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


STALE_SCRIPT = """
import sys
import numpy as np
from dem_lab.core import measure
from dem_lab.core.walls import WALL_AXIS, WALL_SIDE
assert measure.__file__.startswith(sys.argv[1]), measure.__file__
out = measure.wall_overlap_sums(np.array([[0.5e-3, 0.0]]), np.array([1e-3]), np.array([0.0, 1.0, -1.0, 1.0]),
                                WALL_AXIS, WALL_SIDE)
stats = measure.wall_overlap_sums.stats
print(repr(out.tolist()), stats.cache_hits.get(measure.wall_overlap_sums.signatures[0], 0))
"""


def test_an_edit_of_an_inlined_module_recompiles_the_kernel(tmp_path):
    """``measure.wall_overlap_sums`` inlines ``walls.wall_overlap``. In a copy of the package: a first
    run compiles it into the cache, a second loads it from there (the cache is warm), and after an edit
    of ``walls.wall_overlap`` alone (the overlap doubled; ``measure.py`` untouched, so Numba's own key,
    that file, is unchanged) a third run shows the new overlap: the kernel compiled again
    (``core.jit.CACHE_DIR``, one directory per content of the core's sources)."""
    root = Path(__file__).resolve().parent.parent
    copy = tmp_path / "copy"
    shutil.copytree(root / "dem_lab", copy / "dem_lab", ignore=shutil.ignore_patterns("__pycache__"))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), PYTHONPATH=str(copy))

    def run():
        r = subprocess.run([sys.executable, "-c", STALE_SCRIPT, str(copy)], env=env, cwd=tmp_path,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        overlaps, hits = r.stdout.rsplit(" ", 1)
        return ast.literal_eval(overlaps), int(hits)

    first, hits_first = run()
    again, hits_again = run()
    assert first == [0.5e-3, 0.0, 0.0, 0.0] and hits_first == 0
    assert again == first and hits_again == 1, "the second run did not load the cached kernel"
    walls = copy / "dem_lab" / "core" / "walls.py"
    text = walls.read_text()
    body = "    return r - side * (x_axis - wall_coord)\n"
    assert text.count(body) == 1
    walls.write_text(text.replace(body, "    return 2.0 * (r - side * (x_axis - wall_coord))\n"))
    edited, hits_edited = run()
    assert edited == [1e-3, 0.0, 0.0, 0.0] and hits_edited == 0
