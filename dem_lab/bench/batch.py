"""Parallel and batched kernels: threads on the paper specimen, batched against one-by-one specimens.

**Threads.** The kernel benchmark's reference scene (``kernel.reference_state``: the paper
specimen, 5443 discs (``--n`` for another size), Table I, ``P_s = 5 N``, compressed to a held 50 kPa,
walls fixed). Copies
of it are stepped by the serial kernel (``Simulation(threads=None)``, ``simulation.serial_kernel``)
and by the parallel kernel (``simulation.parallel_kernel``) on 1 and on ``--threads`` threads,
in ``run(--chunk)`` calls (the cell's servo requests), ``--steps`` steps per variant per round,
``--repeat`` rounds, medians and the median per-round ratios reported. The variants take turns
(in a new random order each round) so that load from other processes hits every variant alike;
a turn is ``--turn`` steps, by default a whole round, as one simulation runs in a user's test.
``--turn 20`` interleaves call by call: each variant then waits some 12 ms for the others, its
OpenMP threads fall asleep (libgomp spins for about 4 ms here, ``GOMP_SPINCOUNT``) and each call
pays for waking them (docs/benchmarks.md). With ``--before DIR`` (a copy of
``dem_lab/core`` from an earlier commit, e.g. ``git archive <commit> dem_lab | tar -x -C
/tmp/before``, then ``--before /tmp/before/dem_lab/core``; :func:`load_core`) that copy's ``Simulation`` takes its
turn too: the serial kernel before and after, side by side. The kernels also run on a copy
with the discs renumbered at random (``shuffled_*``; specimens of protocol ``random-jacobi-v1``
were numbered so): what the spatial numbering of ``Specimen.generate`` buys. Two perfectly
parallel loops of the kernel's shape (``reference_loops``: one compute-bound, one sweeping as
many bytes as the kernel's state; a step as long as a serial step) take their turns on 1 and on
``--threads`` threads too: what the machine gave such loops in the same minutes
(``compute_loop_T_over_1``, ``memory_loop_T_over_1``).

**Batch.** ``--specimens`` specimens ``Specimen.paper(n=--batch-n, seed=k)``, Table I,
``P_s = 5 N``, relaxed for 2 000 steps and compressed by the walls for 5 000 steps (top/bottom at
0.1 m/s, sides in proportion), then stepped with the walls still moving in requests of
``--chunk`` steps for ``--batch-steps`` steps per round: one after another (``Simulation.run``,
serial kernel) and batched (``core.batch.step_batch`` on ``--threads`` threads) on identical
copies, taking turns request by request. The two sets are checked to be bit-identical at the end.

The other processes' CPU use during each part is reported (from ``/proc/stat``), and so is the
steal (time the host of a virtual machine gave its cores to others): the machine this was
written on is a 2-core VM shared with other work, and a parallel kernel needs free cores.
"""

from __future__ import annotations

import importlib.util
import json
import os
import statistics
import sys
import time
import types
from pathlib import Path

import numpy as np

from . import kernel as kernel_bench
from .machine import machine_info
from .reference_loops import ComputeLoop, MemoryLoop

INWARD = np.array([1.0, -1.0, 1.0, -1.0])


def load_core(path):
    """Import a copy of ``dem_lab/core`` at ``path`` as a separate package ``dem_lab_core_before``; return it.

    A core whose modules import from the package above it (``from .. import bounds``) needs the copy's
    whole ``dem_lab`` beside it (``git archive <commit> dem_lab``): its parent is then registered as the
    package ``dem_lab_before`` (without running its ``__init__``) for those imports to resolve there."""
    path = Path(path)
    name = "dem_lab_core_before"
    if (path.parent / "bounds.py").exists():
        parent = types.ModuleType("dem_lab_before")
        parent.__path__ = [str(path.parent)]
        sys.modules["dem_lab_before"] = parent
        name = "dem_lab_before.core"
    spec = importlib.util.spec_from_file_location(name, path / "__init__.py", submodule_search_locations=[str(path)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    importlib.import_module(name + ".simulation")
    importlib.import_module(name + ".state")
    return mod


def clone(sim, core=None, **kw):
    """A fresh ``Simulation`` (of ``core``, default ``dem_lab.core``) in the state of ``sim``."""
    if core is None:
        from dem_lab import core
    table = core.state.ContactTable.from_arrays(sim.n, sim.contacts.arrays())
    out = core.simulation.Simulation(sim.pos, sim.radius, sim.wall_pos, core.Material(), dt=sim.dt, p_s=sim.p_s,
                                     vel=sim.vel, omega=sim.omega, contacts=table, **kw)
    out.wall_vel[:] = sim.wall_vel
    return out


def renumbered(sim, order):
    """A fresh serial ``Simulation`` in the state of ``sim`` with disc ``k`` = ``sim``'s disc ``order[k]``.

    Pairs are re-indexed and re-sorted; a pair's tangential history does not depend on which
    disc is ``i`` (``n`` and ``t`` both flip), so it is carried as it is.
    """
    from dem_lab.core import Material, Simulation
    from dem_lab.core.state import ContactTable

    n = sim.n
    new = np.empty(n, dtype=np.int64)
    new[order] = np.arange(n)
    c = sim.contacts
    k = int(c.n_pairs[0])
    i, j = new[c.pair_i[:k]], new[c.pair_j[:k]]
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    srt = np.argsort(lo * n + hi, kind="stable")
    arrays = {"pair_i": lo[srt], "pair_j": hi[srt], "pair_fs": c.pair_fs[:k][srt], "pair_fn": c.pair_fn[:k][srt],
              "pair_ft": c.pair_ft[:k][srt], "wall_fs": c.wall_fs[order], "wall_fn": c.wall_fn[order],
              "wall_ft": c.wall_ft[order]}
    out = Simulation(sim.pos[order], sim.radius[order], sim.wall_pos, Material(), dt=sim.dt, p_s=sim.p_s,
                     vel=sim.vel[order], omega=sim.omega[order], contacts=ContactTable.from_arrays(n, arrays))
    out.pos_ref[:] = sim.pos_ref[order]
    out.wall_vel[:] = sim.wall_vel
    return out


def _median_ratio(a, b):
    return statistics.median(x / y for x, y in zip(a, b, strict=True))


def _cpu_ticks():
    """(idle, total, steal) CPU ticks of the machine from /proc/stat, or None. Steal is the time a
    virtual machine's host ran something else while this machine wanted its cores."""
    try:
        v = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    return v[3] + v[4], sum(v), v[7] if len(v) > 7 else 0


class _Load:
    """Machine load while a part runs: load average, the share of CPU time used by other
    processes (busy time of the machine minus this process's CPU time and the steal) and, on a
    virtual machine, the cores' worth of time its host took away (steal)."""

    def __enter__(self):
        self.ticks, self.cpu, self.wall = _cpu_ticks(), time.process_time(), time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.result = {"loadavg_1min_end": os.getloadavg()[0]}
        end = _cpu_ticks()
        if self.ticks and end:
            idle, total, steal = (e - s for e, s in zip(end, self.ticks, strict=True))
            cpus = os.cpu_count() or 1
            wall = time.perf_counter() - self.wall
            busy = (total - idle - steal) / max(total, 1) * cpus * wall
            ours = time.process_time() - self.cpu
            self.result["other_processes_cores"] = max(0.0, busy - ours) / wall
            self.result["host_steal_cores"] = steal / max(total, 1) * cpus


def bench_threads(steps=2000, repeat=5, threads=2, before=None, chunk=20, verbose=False, turn=None,
                  n=kernel_bench.DEFAULT_N) -> dict:
    """Particle-steps per second of the serial and parallel kernels on the reference scene of ``n`` discs."""
    turn = steps if turn is None else max(turn, chunk)
    if turn > steps:
        raise ValueError(f"--turn {turn}: a turn cannot be longer than a round (--steps {steps})")
    ref = kernel_bench.reference_state(n=n, verbose=verbose)
    shuf = renumbered(ref, np.random.default_rng(0).permutation(ref.n))
    variants = {"serial": clone(ref), "parallel_1": clone(ref, threads=1), f"parallel_{threads}":
                clone(ref, threads=threads), "shuffled_serial": clone(shuf),
                f"shuffled_parallel_{threads}": clone(shuf, threads=threads)}
    if before is not None:
        variants["serial_before"] = clone(ref, core=load_core(before))
    for sim in variants.values():
        sim.run(1)  # compile or load from the cache
    variants.update(_reference_loops(variants["serial"], chunk, threads))
    times = {k: [] for k in variants}
    names = list(variants)
    rng = np.random.default_rng(0)  # a fresh order per call: no variant always follows another
    with _Load() as load:
        for _ in range(repeat):
            spent = dict.fromkeys(names, 0.0)
            for _ in range(steps // turn):
                for k in rng.permutation(names):
                    t0 = time.perf_counter()
                    for _ in range(turn // chunk):
                        variants[k].run(chunk)
                    spent[k] += time.perf_counter() - t0
            for k in names:
                times[k].append(spent[k])
    steps = steps // turn * (turn // chunk) * chunk
    n = ref.n
    out = {"particles": n, "steps": steps, "chunk_steps": chunk, "turn_steps": turn, "repeat": repeat,
           "seconds": times, **load.result,
           "particle_steps_per_s": {k: n * steps / statistics.median(v) for k, v in times.items()
                                    if not k.endswith(("_loop_1", f"_loop_{threads}"))},
           f"speedup_{threads}_over_1": _median_ratio(times["parallel_1"], times[f"parallel_{threads}"]),
           **{f"{loop}_loop_{threads}_over_1": _median_ratio(times[f"{loop}_loop_1"], times[f"{loop}_loop_{threads}"])
              for loop in ("compute", "memory")},
           f"speedup_{threads}_over_serial": _median_ratio(times["serial"], times[f"parallel_{threads}"]),
           "parallel_1_over_serial": _median_ratio(times["serial"], times["parallel_1"]),
           "serial_over_shuffled_serial": _median_ratio(times["shuffled_serial"], times["serial"]),
           f"shuffled_speedup_{threads}_over_serial": _median_ratio(times["shuffled_serial"],
                                                                   times[f"shuffled_parallel_{threads}"])}
    if before is not None:
        out["serial_after_over_before"] = _median_ratio(times["serial_before"], times["serial"])
    return out


def _reference_loops(sim, chunk: int, n_threads: int) -> dict:
    """The loops of ``reference_loops`` on 1 and ``n_threads`` threads, their step as long as a
    serial step of ``sim`` now; the memory loop over as many bytes as ``sim``'s state arrays."""
    from dem_lab.core.state import contacts_of, discs_of, walls_of

    t0 = time.perf_counter()
    sim.run(chunk)
    step = (time.perf_counter() - t0) / chunk
    nbytes = sum(a.nbytes for a in discs_of(sim) + walls_of(sim) + contacts_of(sim.contacts))
    out = {}
    for t in (1, n_threads):  # matched() has compiled (or loaded) the loops
        out[f"compute_loop_{t}"] = ComputeLoop.matched(t, step)
        out[f"memory_loop_{t}"] = MemoryLoop.matched(t, step, nbytes)
    return out


def batch_specimens(count=8, n=800, seed0=0, p_s=5.0):
    """``count`` compressed specimens of ``n`` discs (module docstring), walls moving inwards."""
    from dem_lab.core import Material, Simulation
    from dem_lab.specimen import Specimen

    sims = []
    for k in range(count):
        spec = Specimen.paper(n=n, seed=seed0 + k)
        sim = Simulation(spec.pos, spec.radius, spec.wall_pos, Material(), dt=kernel_bench.DT, p_s=p_s)
        sim.run(2000)
        w = spec.wall_pos
        sim.wall_vel[:] = 0.1 * INWARD * np.r_[[w[1] - w[0]] * 2, [w[3] - w[2]] * 2] / (w[3] - w[2])
        sim.run(5000)
        sims.append(sim)
    return sims


def bench_batch(count=8, n=800, chunk=20, steps=2000, repeat=5, threads=2) -> dict:
    """Throughput of ``count`` specimens stepped one after another against batched."""
    from dem_lab.core import threads as use_threads
    from dem_lab.core.batch import step_batch

    base = batch_specimens(count, n)
    seq = [clone(s) for s in base]
    bat = [clone(s) for s in base]
    with use_threads(threads):
        step_batch(bat, [1] * count)  # compile or load from the cache
    for s in seq:
        s.run(1)
    rebuilds0 = [s.rebuilds for s in seq]
    times = {"sequential": [], "batched": []}
    with _Load() as load:
        for _ in range(repeat):
            spent = {"sequential": 0.0, "batched": 0.0}
            for c in range(steps // chunk):
                for name in (("sequential", "batched") if c % 2 == 0 else ("batched", "sequential")):
                    t0 = time.perf_counter()
                    if name == "sequential":
                        for s in seq:
                            s.run(chunk)
                    else:
                        with use_threads(threads):
                            errors = step_batch(bat, [chunk] * count)
                        if any(errors):
                            raise next(e for e in errors if e is not None)
                    spent[name] += time.perf_counter() - t0
            for name, v in spent.items():
                times[name].append(v)
    identical = all(np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel) and a.step_count == b.step_count
                    for a, b in zip(seq, bat, strict=True))
    total = sum(s.n for s in base) * (steps // chunk) * chunk
    return {"specimens": count, "particles_each": n, "chunk_steps": chunk, "steps": steps, "repeat": repeat,
            "threads": threads, "seconds": times, **load.result,
            "particle_steps_per_s": {k: total / statistics.median(v) for k, v in times.items()},
            "batched_over_sequential": _median_ratio(times["sequential"], times["batched"]),
            "bit_identical": bool(identical),
            "rebuilds_per_specimen": [s.rebuilds - r for s, r in zip(seq, rebuilds0, strict=True)]}


def run(steps=2000, repeat=5, threads=2, before=None, count=8, n=800, chunk=20, batch_steps=2000,
        parts=("threads", "batch"), verbose=False, turn=None, threads_n=kernel_bench.DEFAULT_N) -> dict:

    out = {"benchmark": "batch", **machine_info()}
    if "threads" in parts:
        out["threads"] = bench_threads(steps, repeat, threads, before, chunk, verbose, turn, threads_n)
    if "batch" in parts:
        out["batch"] = bench_batch(count, n, chunk, batch_steps, repeat, threads)
    return out


def _load_text(r) -> str:
    other = r.get("other_processes_cores")
    return (f" [other processes used {other:.2f} cores, the host took {r['host_steal_cores']:.2f} (steal), "
            f"load average {r['loadavg_1min_end']:.1f}]" if other is not None else "")


def add_arguments(p) -> None:
    p.add_argument("--threads", type=int, default=2, help="thread count of the parallel and batched runs (default 2)")
    p.add_argument("--steps", type=int, default=2000, help="timed steps per round on the paper specimen")
    p.add_argument("--n", type=int, default=kernel_bench.DEFAULT_N,
                   help=f"discs of the threads part's reference scene (default the paper's {kernel_bench.DEFAULT_N})")
    p.add_argument("--repeat", type=int, default=5, help="rounds; medians are reported")
    p.add_argument("--before", default=None, help="a copy of dem_lab/core from an earlier commit, timed alongside")
    p.add_argument("--specimens", type=int, default=8, help="batched specimens (default 8)")
    p.add_argument("--batch-n", type=int, default=800, help="discs per batched specimen (default 800)")
    p.add_argument("--chunk", type=int, default=20, help="steps per run() call or batch request (default 20, the "
                   "cell's servo interval); the batch part's variants take turns chunk by chunk")
    p.add_argument("--turn", type=int, default=None, help="threads part: steps each variant runs (in --chunk calls) "
                   "before the next takes its turn (default --steps: one turn per round; --turn 20 interleaves "
                   "call by call, which leaves the OpenMP threads idle long enough to fall asleep)")
    p.add_argument("--batch-steps", type=int, default=2000, help="steps per specimen per round in the batch part")
    p.add_argument("--only", choices=("threads", "batch"), default=None, help="run one part only")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def main(args) -> int:
    parts = (args.only,) if args.only else ("threads", "batch")
    out = run(args.steps, args.repeat, args.threads, args.before, args.specimens, args.batch_n, args.chunk,
              args.batch_steps, parts, verbose=not args.json, turn=args.turn, threads_n=args.n)
    if args.json:
        print(json.dumps(out))
        return 0
    t = args.threads
    if "threads" in out:
        r = out["threads"]
        rates = ", ".join(f"{k} {v / 1e6:.2f}" for k, v in r["particle_steps_per_s"].items())
        before = (f"; serial after/before {r['serial_after_over_before']:.3f}"
                  if "serial_after_over_before" in r else "")
        print(f"threads: {r['particles']} discs, M particle-steps/s: {rates}; {t} threads / 1 thread "
              f"{r[f'speedup_{t}_over_1']:.2f}x, / serial {r[f'speedup_{t}_over_serial']:.2f}x, "
              f"1 thread / serial {r['parallel_1_over_serial']:.2f}x (perfectly parallel reference loops of its "
              f"shape, {t} threads / 1: compute-bound {r[f'compute_loop_{t}_over_1']:.2f}x, sweeping as many bytes "
              f"as its state {r[f'memory_loop_{t}_over_1']:.2f}x); spatial / random numbering: serial "
              f"{r['serial_over_shuffled_serial']:.2f}x, random numbering {t} threads / serial "
              f"{r[f'shuffled_speedup_{t}_over_serial']:.2f}x"
              f"{before}{_load_text(r)}")
    if "batch" in out:
        r = out["batch"]
        print(f"batch: {r['specimens']} x {r['particles_each']} discs in requests of {r['chunk_steps']} steps: "
              f"sequential {r['particle_steps_per_s']['sequential'] / 1e6:.2f}, batched "
              f"{r['particle_steps_per_s']['batched'] / 1e6:.2f} M particle-steps/s = "
              f"{r['batched_over_sequential']:.2f}x on {t} threads; bit-identical {r['bit_identical']}{_load_text(r)}")
    return 0
