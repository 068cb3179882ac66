"""What the machine gives two perfectly parallel loops: references for the thread benchmark.

On shared and virtual machines the speed of each core wanders from one minute to the next
(docs/benchmarks.md gives what a compute-bound ``prange`` got on 2 threads). The thread
benchmark therefore runs two reference loops as variants taking turns with the kernels, so a
kernel's 2-thread figure can be read against what the machine gave in the same minutes.

Both have the shape of the parallel step kernel: one ``prange`` region per step, called from a
compiled loop over the steps, the step's work split evenly over the threads, a step on one
thread as long as the serial kernel's step. They differ in what a step does:

* :class:`ComputeLoop`: each thread runs a chain of dependent multiply-adds (``x = a x + b``,
  no ``fastmath``, so the chain is neither reassociated nor vectorised) and touches no memory.
  Its ratio is the speed of the second core against the first plus the region launches: below
  2 by what the machine withholds that minute.
* :class:`MemoryLoop`: each thread sweeps its share of two arrays as large as the kernel's
  state arrays (``a = s a + b``). Its ratio adds the caches: split over two cores, each half of
  the state may fit a core's cache where the whole did not fit one, and the ratio can exceed 2.

Neither bounds the kernel (it has both kinds of work, plus serial parts); together they show
whether a low figure came from the machine or from the kernel.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit, prange

from dem_lab.core.parallel import threads

SLOPE, OFFSET = 0.999999, 1e-6  # x -> OFFSET / (1 - SLOPE) = 1: no overflow, no denormals


@njit(parallel=True, cache=True)
def chain_region(length, out):
    """One region: ``out[c]`` = ``length`` steps of ``x = SLOPE x + OFFSET`` from ``x = c``, chain
    ``c`` on its own thread."""
    for c in prange(out.shape[0]):
        x = float(c)
        for _ in range(length):
            x = x * SLOPE + OFFSET
        out[c] = x


@njit(parallel=True, cache=True)
def sweep_region(sweeps, a, b, n_chunks):
    """One region: ``sweeps`` times ``a = SLOPE a + b`` over chunk ``c`` of the arrays, chunk ``c``
    (``n_chunks`` even slices) on its own thread."""
    n = a.shape[0]
    for c in prange(n_chunks):
        for _ in range(sweeps):
            for i in range(n * c // n_chunks, n * (c + 1) // n_chunks):
                a[i] = a[i] * SLOPE + b[i]


@njit(cache=True)
def chain_steps(n_steps, length, out):
    """``n_steps`` regions of :func:`chain_region`, as the step kernel runs one region per step."""
    for _ in range(n_steps):
        chain_region(length, out)


@njit(cache=True)
def sweep_steps(n_steps, sweeps, a, b, n_chunks):
    """``n_steps`` regions of :func:`sweep_region`."""
    for _ in range(n_steps):
        sweep_region(sweeps, a, b, n_chunks)


def _seconds(loop, n_steps: int) -> float:
    loop.run(1)  # compile or load from the cache
    t0 = time.perf_counter()
    loop.run(n_steps)
    return (time.perf_counter() - t0) / n_steps


class ComputeLoop:
    """:func:`chain_region` on ``n_threads`` threads, a step being ``work`` chain links in all."""

    def __init__(self, n_threads: int, work: int):
        self.n_threads = n_threads
        self.length = max(1, work // n_threads)
        self.out = np.zeros(n_threads)

    def run(self, n_steps: int) -> None:
        with threads(self.n_threads):
            chain_steps(n_steps, self.length, self.out)

    @classmethod
    def matched(cls, n_threads: int, seconds_per_step: float) -> ComputeLoop:
        """The loop whose step takes one thread ``seconds_per_step`` (s) on this machine now."""
        probe = cls(1, 100_000)
        per_link = _seconds(probe, 50) / probe.length
        return cls(n_threads, max(1, round(seconds_per_step / per_link)))


class MemoryLoop:
    """:func:`sweep_region` on ``n_threads`` threads over two arrays of ``nbytes`` (B) in all,
    ``sweeps`` sweeps per step."""

    def __init__(self, n_threads: int, nbytes: int, sweeps: int = 1):
        self.n_threads = n_threads
        self.sweeps = max(1, sweeps)
        n = max(n_threads, nbytes // 16)
        self.a, self.b = np.ones(n), np.full(n, OFFSET)

    def run(self, n_steps: int) -> None:
        with threads(self.n_threads):
            sweep_steps(n_steps, self.sweeps, self.a, self.b, self.n_threads)

    @classmethod
    def matched(cls, n_threads: int, seconds_per_step: float, nbytes: int) -> MemoryLoop:
        """The loop over ``nbytes`` whose step takes one thread about ``seconds_per_step`` (s) now
        (whole sweeps: at least one)."""
        per_sweep = _seconds(cls(1, nbytes), 50)
        return cls(n_threads, nbytes, round(seconds_per_step / per_sweep))
