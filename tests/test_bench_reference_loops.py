"""The reference loops of the thread benchmark (``dem_lab.bench.reference_loops``) do the work they name:
a wrong or optimised-away loop would make the benchmark's machine reference meaningless."""

import numpy as np

from dem_lab.bench.reference_loops import OFFSET, SLOPE, ComputeLoop, MemoryLoop, chain_region, sweep_region


def test_chain_region_runs_every_link_of_every_chain():
    out = np.zeros(3)
    chain_region(1000, out)
    for c in range(3):
        x = float(c)
        for _ in range(1000):
            x = x * SLOPE + OFFSET
        assert out[c] == x  # bit for bit: no fastmath, so no reassociation


def test_sweep_region_sweeps_each_chunk_the_given_times():
    a, b = np.linspace(0.0, 1.0, 1001), np.full(1001, 0.25)
    want = a.copy()
    for _ in range(3):
        want = want * SLOPE + b
    sweep_region(3, a, b, 4)  # 1001 elements in 4 uneven chunks: none left out, none swept twice
    np.testing.assert_array_equal(a, want)


def test_loops_split_one_step_over_their_threads():
    assert ComputeLoop(1, 1000).length == 1000 and ComputeLoop(2, 1000).length == 500
    one, two = MemoryLoop(1, 16_000, sweeps=2), MemoryLoop(2, 16_000, sweeps=2)
    assert one.a.nbytes + one.b.nbytes == 16_000 and two.a.size == one.a.size
    one.run(1)
    np.testing.assert_array_equal(one.a, (np.ones(1000) * SLOPE + OFFSET) * SLOPE + OFFSET)
