"""Kernel throughput on the reference scene: particle-steps per second of ``Simulation.run``.

Reference scene (protocol ``PREP_PROTOCOL``): the paper specimen (``Specimen.paper(n=5443)``,
seed section 3.2) with Table I contacts and ``P_s = 5 N`` at every particle contact (Eq. 5),
at the paper's ``dt = 2e-7 s``. It is first given a real contact network:

1. 5 000 steps with the walls fixed (the generation overlaps relax);
2. isotropic compression by the walls at equal strain rates (the top/bottom walls at
   ``--prep-speed`` m/s, the side walls at half of it) in chunks of 2 000 steps, each followed by
   1 000 steps with the walls fixed; it stops when the mean wall stress
   ``p = (sigma_x + sigma_y) / 2`` of a held chunk reaches ``--prep-stress`` (Pa);
3. 5 000 steps with the walls fixed.

The prepared state is cached as ``.npz`` next to the specimen library
(``$DEM_LAB_SPECIMENS``), so it is made once. Then, with the walls fixed, one step is run to
warm up and ``--steps`` steps are timed ``--repeat`` times; the median is reported.

With ``--vs-one`` the run is side by side: a one-thread simulation and a ``--threads`` one of the
same scene take turns, ``--repeat`` timed runs each, and the ratio of their median throughputs
is reported (``threads_vs_one``). ``--load k`` starts ``k`` CPU-bound processes
(``python -c 'while True: pass'``) for the timed part, as other work on a shared machine would
be; ``--no-adapt`` runs the parallel kernel even where the kernel chooser
(``core.parallel.KernelChooser``) would run the serial one, to measure the kernel itself.

Compile time is measured separately: the first call of the compiled step kernel in a fresh
process (``compile_seconds``: a compile, or a load from Numba's on-disk cache when it is warm)
and, with ``--cold``, in a subprocess with an empty ``NUMBA_CACHE_DIR`` (a true compile).
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..atomic import replacing
from .machine import machine_info

PREP_PROTOCOL = "bench-kernel-v2"
DEFAULT_N = 5443
DEFAULT_P_S = 5.0        # N, seed Table I runs use P_s = 5, 10, 20 N
DEFAULT_STRESS = 50e3    # Pa, a modest isotropic stress (seed Fig. 6 range 2 - 2000 kPa)
DEFAULT_SPEED = 0.1      # m/s, top/bottom wall speed while preparing
DT = 2e-7                # s, seed Table I time increment


def _library_dir() -> Path:
    return Path(os.environ.get("DEM_LAB_SPECIMENS", Path.home() / ".cache" / "dem-lab" / "specimens"))


def wall_stresses(sim) -> np.ndarray:
    """Normal stress on each wall (Pa): wall load / (current wall length x thickness)."""
    w = sim.wall_pos
    length = np.array([w[3] - w[2], w[3] - w[2], w[1] - w[0], w[1] - w[0]])
    return sim.wall_load / (length * sim.material.thickness)


def _mean_stress(sim, steps: int, samples: int = 10) -> float:
    """Mean of ``p = (sigma_x + sigma_y) / 2`` (Pa) sampled ``samples`` times over ``steps`` steps."""
    acc = 0.0
    for _ in range(samples):
        sim.run(steps // samples)
        acc += float(np.mean(wall_stresses(sim)))
    return acc / samples


def prepare(n: int = DEFAULT_N, seed: int = 0, p_s: float = DEFAULT_P_S, stress: float = DEFAULT_STRESS,
            speed: float = DEFAULT_SPEED, max_strain: float = 0.06, verbose: bool = False):
    """Build the reference scene by the protocol of the module docstring; return a ``Simulation``."""
    from dem_lab.core import Material, Simulation
    from dem_lab.specimen import Specimen

    spec = Specimen.paper(n=n, seed=seed)
    sim = Simulation(spec.pos, spec.radius, spec.wall_pos, material=Material(), dt=DT, p_s=p_s)
    w0 = spec.wall_pos.copy()
    area0 = (w0[1] - w0[0]) * (w0[3] - w0[2])
    inward = speed * np.array([1.0, -1.0, 1.0, -1.0]) * np.r_[[w0[1] - w0[0]] * 2, [w0[3] - w0[2]] * 2] / (
        w0[3] - w0[2])
    sim.run(5000)
    p = 0.0
    while p < stress:
        strain = 1.0 - (sim.wall_pos[1] - sim.wall_pos[0]) * (sim.wall_pos[3] - sim.wall_pos[2]) / area0
        if strain > max_strain:
            raise RuntimeError(f"reference scene: p = {p:.4g} Pa < {stress:.4g} Pa at volumetric strain {strain:.4f}")
        sim.wall_vel[:] = inward
        sim.run(2000)
        sim.wall_vel[:] = 0.0
        p = _mean_stress(sim, 1000)
        if verbose:
            print(f"  prep: strain {strain:.4f}, held p = {p / 1e3:.1f} kPa, contacts {len(sim.active_pairs())}",
                  file=sys.stderr)
    sim.run(5000)
    return sim


def reference_state(n: int = DEFAULT_N, seed: int = 0, p_s: float = DEFAULT_P_S, stress: float = DEFAULT_STRESS,
                    speed: float = DEFAULT_SPEED, cache: bool = True, verbose: bool = False,
                    threads: int | None = None):
    """The reference scene as a fresh ``Simulation`` (walls fixed), from the cache when present.

    ``threads`` is passed to ``Simulation`` when it takes a thread count (a parallel step
    kernel); otherwise the serial kernel runs.
    """
    import inspect

    from dem_lab.core import Material, Simulation
    from dem_lab.core.state import ContactTable

    path = _library_dir() / (f"{PREP_PROTOCOL}_n{int(n)}_seed{int(seed)}_ps{p_s:g}_p{stress:g}_v{speed:g}.npz")
    if cache and path.exists():
        d = dict(np.load(path))
    else:
        sim = prepare(n, seed, p_s, stress, speed, verbose=verbose)
        d = {"pos": sim.pos, "vel": sim.vel, "omega": sim.omega, "radius": sim.radius,
             "wall_pos": sim.wall_pos, **sim.contacts.arrays()}
        if cache:
            path.parent.mkdir(parents=True, exist_ok=True)
            with replacing(path, suffix=".npz") as tmp:
                np.savez(tmp, **d)
    contacts = ContactTable.from_arrays(len(d["radius"]), {k: d[k] for k in (
        "pair_i", "pair_j", "pair_fs", "pair_fn", "pair_ft", "wall_fs", "wall_fn", "wall_ft")})
    extra = {"threads": threads} if threads and "threads" in inspect.signature(Simulation).parameters else {}
    return Simulation(d["pos"], d["radius"], d["wall_pos"], material=Material(), dt=DT, p_s=p_s,
                      vel=d["vel"], omega=d["omega"], contacts=contacts, **extra)


def state_bytes(sim) -> int:
    """Bytes held by the core state of a ``Simulation``: per-disc arrays plus the contact table."""
    arrays = [sim.pos, sim.vel, sim.omega, sim.radius, sim.mass, sim.inertia, sim.inv_mass, sim.inv_inertia,
              sim.pos_ref, sim.force, sim.torque]
    c = sim.contacts
    arrays += [c.pair_i, c.pair_j, c.pair_fs, c.pair_fn, c.pair_ft, c.wall_fs, c.wall_fn, c.wall_ft]
    return int(sum(a.nbytes for a in arrays))


def first_call_seconds() -> float:
    """Seconds of the first ``Simulation.run`` in this process (compile or cache load of the kernels)."""
    from dem_lab.core import Simulation

    sim = Simulation([[0.0, 0.0], [4.99e-3, 0.0]], [2.5e-3, 2.5e-3], [-0.1, 0.1, -0.1, 0.1])
    t0 = time.perf_counter()
    sim.run(1)
    return time.perf_counter() - t0


def cold_compile_seconds() -> float:
    """First-call seconds in a subprocess with an empty ``NUMBA_CACHE_DIR`` (a true compile)."""
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        code = "from dem_lab.bench.kernel import first_call_seconds; print(first_call_seconds())"
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def time_steps(sim, steps: int, repeat: int = 3) -> list[float]:
    """Wall-clock seconds of ``repeat`` runs of ``steps`` steps (walls as set on ``sim``)."""
    sim.run(1)
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        sim.run(steps)
        out.append(time.perf_counter() - t0)
    return out


def check_arguments(n, steps, threads, repeat, seed, p_s, stress) -> None:
    """The benchmark's arguments against their bounds (docs/limits.md): ``threads`` (None: Numba's
    default) from 1 to Numba's thread count; the others as the lab API takes them."""
    import numba

    from dem_lab import bounds as B

    B.check_discs("n", n)
    for name, value, bound in (("steps", steps, B.STEPS), ("repeat", repeat, B.REPEATS), ("seed", seed, B.SEED),
                               ("p_s", p_s, B.P_S_N), ("stress", stress, B.STRESS_PA)):
        bound.check(name, value)
    if threads is not None:
        B.Bound(1, numba.config.NUMBA_NUM_THREADS, integer=True).check("threads", threads)


def run(n: int = DEFAULT_N, steps: int = 2000, threads: int | None = None, repeat: int = 3, seed: int = 0,
        p_s: float = DEFAULT_P_S, stress: float = DEFAULT_STRESS, cold: bool = False, verbose: bool = False) -> dict:
    """Run the kernel benchmark; return the result dict (see ``main``). A bad argument is a
    :class:`~dem_lab.bounds.BoundsError` naming it, before anything runs."""
    import numba

    check_arguments(n=n, steps=steps, threads=threads, repeat=repeat, seed=seed, p_s=p_s, stress=stress)
    compile_s = first_call_seconds()
    if threads:
        numba.set_num_threads(int(threads))
    t0 = time.perf_counter()
    sim = reference_state(n, seed, p_s, stress, verbose=verbose, threads=threads)
    prep_s = time.perf_counter() - t0
    # the parallel kernel runs when threads > 1 and the threading layer scales (core.parallel)
    parallel = sim.threading_layer != "serial"
    t0 = time.perf_counter()
    sim.run(1)  # the first call of the kernel this scene uses (a compile for a parallel kernel)
    first_scene_s = time.perf_counter() - t0
    rebuilds0 = sim.rebuilds
    times = time_steps(sim, steps, repeat)
    seconds = statistics.median(times)
    n_contacts = len(sim.active_pairs())
    out = {
        "benchmark": "kernel",
        "scene": f"{PREP_PROTOCOL}: Specimen.paper(n={n}, seed={seed}), Table I, P_s = {p_s:g} N, "
                 f"compressed until a held p >= {stress / 1e3:g} kPa, then walls fixed",
        "particles": int(sim.n), "steps": int(steps), "seconds": seconds,
        "particle_steps_per_s": sim.n * steps / seconds,
        # the serial step kernel (simulation.serial_kernel) runs on one thread whatever Numba's setting
        "threads": int(threads) if parallel else 1, "numba_threads": int(numba.get_num_threads()),
        "kernel_parallel": parallel, "repeats_seconds": times, "compile_seconds": compile_s,
        "first_call_in_scene_seconds": first_scene_s,
        "prepare_seconds": prep_s, "dt_s": sim.dt, "p_s_N": p_s,
        "mean_wall_stress_kPa": float(np.mean(wall_stresses(sim))) / 1e3,
        "contacts": n_contacts, "coordination": 2.0 * n_contacts / sim.n,
        "verlet_pairs": int(sim.contacts.n_pairs[0]), "rebuilds_while_timed": int(sim.rebuilds - rebuilds0),
        "state_bytes_per_particle": state_bytes(sim) / sim.n,
        "peak_rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "kernel_threading_layer": sim.threading_layer,
        # with threads, the kernel chooser (core.parallel.KernelChooser) may have run the serial kernel
        "chooser_runs_parallel": bool(parallel and sim.chooser.use_parallel), "chooser_probes": sim.chooser.probes,
        **machine_info(),
    }
    if cold:
        out["compile_seconds_cold"] = cold_compile_seconds()
    return out


@contextlib.contextmanager
def cpu_load(k: int):
    """``k`` CPU-bound Python processes running for the enclosed block (stopped on exit)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(k)]
    try:
        time.sleep(1.0 if procs else 0.0)  # let the scheduler see them busy
        yield
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


def run_vs_one(n: int = DEFAULT_N, steps: int = 2000, threads: int = 2, repeat: int = 5, seed: int = 0,
               p_s: float = DEFAULT_P_S, stress: float = DEFAULT_STRESS, load: int = 0, adapt: bool = True,
               verbose: bool = False) -> dict:
    """One thread against ``threads`` side by side (module docstring, ``--vs-one``); the result dict."""
    import numba

    check_arguments(n=n, steps=steps, threads=threads, repeat=repeat, seed=seed, p_s=p_s, stress=stress)
    from dem_lab import bounds as B

    B.LOAD_PROCESSES.check("load", load)
    numba.set_num_threads(int(threads))
    one = reference_state(n, seed, p_s, stress, verbose=verbose, threads=1)
    many = reference_state(n, seed, p_s, stress, verbose=verbose, threads=threads)
    many.adapt_threads = adapt
    times = {"one": [], "many": []}
    with cpu_load(load):
        for sim in (one, many):
            sim.run(1)  # compiles, and the chooser's first probe: under the load, as a user's run starts
        load_before = list(os.getloadavg())
        for _ in range(repeat):
            for key, sim in (("one", one), ("many", many)):
                t0 = time.perf_counter()
                sim.run(steps)
                times[key].append(time.perf_counter() - t0)
        load_after = list(os.getloadavg())
    rate = {k: n * steps / statistics.median(v) for k, v in times.items()}
    return {"benchmark": "kernel-vs-one", "particles": int(one.n), "steps": int(steps), "threads": int(threads),
            "load_processes": int(load), "adapt_threads": bool(adapt), "repeats_seconds": times,
            "one_thread_particle_steps_per_s": rate["one"], "threads_particle_steps_per_s": rate["many"],
            "threads_vs_one": rate["many"] / rate["one"],
            "threads_vs_one_total_time": sum(times["one"]) / sum(times["many"]),
            "kernel_threading_layer": many.threading_layer, "chooser_probes": many.chooser.probes,
            "chooser_runs_parallel": bool(many.chooser.use_parallel),
            "load_average_before": load_before, "load_average_after": load_after, **machine_info()}


def add_arguments(p) -> None:
    p.add_argument("--n", type=int, default=DEFAULT_N, help="number of discs (default: the paper's 5443)")
    p.add_argument("--steps", type=int, default=2000, help="timed steps per repeat (default 2000)")
    p.add_argument("--threads", type=int, default=None,
                   help="threads: Numba's thread count, and the parallel step kernel's when Simulation has one "
                        "(otherwise the serial kernel runs and threads = 1 is reported)")
    p.add_argument("--repeat", type=int, default=3, help="timed repeats; the median is reported")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--p-s", type=float, default=DEFAULT_P_S, help="adhesive force per contact (N), default 5")
    p.add_argument("--stress", type=float, default=DEFAULT_STRESS, help="preparation stress (Pa), default 50e3")
    p.add_argument("--cold", action="store_true", help="also time a compile with an empty Numba cache")
    p.add_argument("--vs-one", action="store_true",
                   help="time one thread and --threads (default 2) side by side, in turns; report the ratio")
    p.add_argument("--load", type=int, default=0, help="CPU-bound processes to run beside the timed part")
    p.add_argument("--no-adapt", action="store_true",
                   help="always run the parallel kernel (no kernel chooser), to measure the kernel itself")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def main_vs_one(args) -> int:
    out = run_vs_one(n=args.n, steps=args.steps, threads=args.threads or 2, repeat=args.repeat, seed=args.seed,
                     p_s=args.p_s, stress=args.stress, load=args.load, adapt=not args.no_adapt,
                     verbose=not args.json)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"kernel, {out['particles']} discs x {out['steps']} steps, {out['load_processes']} CPU-bound "
              f"process(es) beside: 1 thread {out['one_thread_particle_steps_per_s'] / 1e6:.2f}, "
              f"{out['threads']} threads {out['threads_particle_steps_per_s'] / 1e6:.2f} M particle-steps/s = "
              f"{out['threads_vs_one']:.2f}x (chooser {'on' if out['adapt_threads'] else 'off'}, runs "
              f"{'parallel' if out['chooser_runs_parallel'] else 'serial'}); load average "
              f"{out['load_average_before'][0]:.2f} -> {out['load_average_after'][0]:.2f}")
    return 0


def main(args) -> int:
    if args.vs_one:
        return main_vs_one(args)
    out = run(n=args.n, steps=args.steps, threads=args.threads, repeat=args.repeat, seed=args.seed,
              p_s=args.p_s, stress=args.stress, cold=args.cold, verbose=not args.json)
    if args.json:
        print(json.dumps(out))
    else:
        cold = f", cold compile {out['compile_seconds_cold']:.1f} s" if "compile_seconds_cold" in out else ""
        print(f"kernel: {out['particles']} discs x {out['steps']} steps in {out['seconds']:.3f} s = "
              f"{out['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s ({out['threads']} thread(s), "
              f"coordination {out['coordination']:.2f}, p = {out['mean_wall_stress_kPa']:.1f} kPa); "
              f"first call {out['compile_seconds']:.2f} s{cold}; "
              f"core state {out['state_bytes_per_particle']:.0f} B/disc")
    return 0
