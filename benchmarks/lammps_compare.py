"""Side-by-side throughput of the dem-lab kernel and LAMMPS on the same disc assembly.

Usage::

    python benchmarks/lammps_compare.py [--n 5443] [--steps 2000] [--repeat 3]
                                        [--style hooke-history|granular|both] [--out FILE] [--keep DIR]

A small run (the tests' smoke run): ``--n 80 --steps 50 --repeat 1``. Without LAMMPS on PATH the
script times our kernel, writes the LAMMPS inputs it would run (into ``--keep``) with their parameter
mapping, and says in the JSON (``"lammps": null``, ``lammps_note``) that LAMMPS did not run.

The assembly is the kernel benchmark's reference scene (``dem_lab.bench.kernel``: the paper
specimen with ``P_s = 5 N``, compressed to a contact network, walls fixed). It is written as a
LAMMPS 2D granular input with the same contact parameters, LAMMPS is run serially (one MPI
rank, no ``-sf`` suffix, ``OMP_NUM_THREADS=1``) when ``lmp`` or ``lmp_serial`` is on PATH, and
our kernel is timed on the identical assembly for the same number of steps in the same process
run, before and after each LAMMPS run. The ratio printed is ours / LAMMPS particle-steps per
second (medians of the repeats, and of the best runs); a JSON result is written.

Parameter mapping (SI, slab of thickness ``t``; ``Material.pair_law``, ``Material.wall_law``)
---------------------------------------------------------------------------
* ``units si``, ``dimension 2``, ``atom_style sphere``, ``fix nve/sphere`` + ``fix enforce2d``.
* mass: ``set group all density/disc (rho t)`` gives ``m = rho t pi r^2`` (kg), our disc mass.
* stiffness: LAMMPS ``Kn``, ``Kt`` are force/distance: ``Kn = kn t``, ``Kt = ks t`` (N/m).
* damping: **gran/hooke/history damping is per unit mass**: the normal damping force is
  ``m_eff gamma_n v_n`` with ``gamma_n`` in 1/s, ``m_eff = m_i m_j / (m_i + m_j)``, while ours
  (seed Table I) is ``etan t v_n`` with a dashpot in N s/m independent of the masses. The exact
  conversion ``gamma_n = etan t / m_eff`` therefore depends on the pair: one global ``gamma_n``
  can match only one pair type. We use the contact-count-weighted mean of ``1 / m_eff`` over the
  assembly's contacts (and ``m_eff = m_i`` for the walls), and report the per-type mismatch.
  ``--style granular`` uses ``pair_style granular`` with ``damping velocity`` (damping force
  ``eta_n0 v_n``, mass-independent) and ``tangential linear_history`` with
  ``x_gamma_t = etas / etan``: an exact match of the Table I dashpots.
* friction ``xmu = tan(phi_mu)`` (16 deg), tangential damping on (``dampflag = 1``).
* walls: ``fix wall/gran`` with the particle-platen values on ``xplane`` and ``yplane`` at our
  wall positions (friction per wall pair as ``Material.wall_law`` gives it).
* neighbour skin: ours (``Simulation.skin``), ``neigh_modify delay 0 every 1 check yes``.

Known differences that do not change the work per step: LAMMPS keeps tensile normal forces at
the end of a contact in gran/hooke/history (we clip, seed section 3.1); LAMMPS has no adhesion
``P_s`` (one extra multiply-add per contact in ours); LAMMPS starts with zero tangential
history; LAMMPS integrates with velocity Verlet, we with leap-frog.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from dem_lab.bench import kernel
from dem_lab.bench.machine import machine_info


def lammps_executable() -> str | None:
    for name in ("lmp", "lmp_serial"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _inv_meff_mean(sim) -> tuple[float, dict]:
    """Contact-weighted mean of 1 / m_eff (1/kg) over particle contacts, and m_eff per pair type."""
    k = sim.active_pairs()
    i, j = sim.contacts.pair_i[k], sim.contacts.pair_j[k]
    inv = 1.0 / sim.mass[i] + 1.0 / sim.mass[j]
    r = np.unique(np.round(sim.radius, 12))
    m = {float(rr): float(sim.mass[np.argmin(np.abs(sim.radius - rr))]) for rr in r}
    types = {}
    for a in r:
        for b in r:
            if b >= a:
                types[f"{2e3 * a:g}mm-{2e3 * b:g}mm"] = m[a] * m[b] / (m[a] + m[b])
    return float(np.mean(inv)), types


def write_lammps_input(sim, steps: int, repeat: int, folder: Path, style: str) -> tuple[Path, dict]:
    """Write ``data.discs`` and ``in.discs`` for the assembly of ``sim``; return the input path and the mapping."""
    mat = sim.material
    pair, wall = mat.pair_law(), mat.wall_law()
    kn, ks, etan, etas, mu = pair.kn, pair.ks, pair.etan, pair.etas, pair.mu
    kn_w, ks_w, etan_w, etas_w, mu_w = wall.kn, wall.ks, wall.etan, wall.etas, wall.mu
    # wall friction: one coefficient, or one per wall [left, right, bottom, top]
    mu_x, _, mu_y, _ = (float(v) for v in np.broadcast_to(np.asarray(mu_w, dtype=float), (4,)))
    inv_meff, types = _inv_meff_mean(sim)
    inv_m_wall = float(np.mean(1.0 / sim.mass))
    mapping = {"style": style, "Kn_N_per_m": kn, "Kt_N_per_m": ks, "xmu": mu, "Kn_wall_N_per_m": kn_w,
               "Kt_wall_N_per_m": ks_w, "xmu_wall_x": mu_x, "xmu_wall_y": mu_y,
               "areal_density_kg_per_m2": mat.density * mat.thickness}
    if style == "hooke-history":
        g = {"gamma_n": etan * inv_meff, "gamma_t": etas * inv_meff,
             "gamma_n_wall": etan_w * inv_m_wall, "gamma_t_wall": etas_w * inv_m_wall}
        mapping.update({f"{k}_per_s": v for k, v in g.items()})
        mapping["m_eff_used_kg"] = 1.0 / inv_meff
        mapping["damping_mismatch_by_pair_type"] = {
            t: (1.0 / inv_meff) / m_eff - 1.0 for t, m_eff in types.items()}  # LAMMPS eta / ours - 1
        pair = (f"pair_style gran/hooke/history {kn:.10g} {ks:.10g} {g['gamma_n']:.10g} {g['gamma_t']:.10g} "
                f"{mu:.10g} 1\npair_coeff * *")
        walls = [(f"hooke/history {kn_w:.10g} {ks_w:.10g} {g['gamma_n_wall']:.10g} {g['gamma_t_wall']:.10g} "
                  f"{m:.10g} 1") for m in (mu_x, mu_y)]
    elif style == "granular":
        mapping.update({"eta_n0_N_s_per_m": etan, "x_gamma_t": etas / etan, "eta_n0_wall": etan_w,
                        "x_gamma_t_wall": etas_w / etan_w})
        pair = (f"pair_style granular\npair_coeff * * hooke {kn:.10g} {etan:.10g} tangential linear_history "
                f"{ks:.10g} {etas / etan:.10g} {mu:.10g} damping velocity limit_damping")
        walls = [(f"granular hooke {kn_w:.10g} {etan_w:.10g} tangential linear_history {ks_w:.10g} "
                  f"{etas_w / etan_w:.10g} {m:.10g} damping velocity limit_damping") for m in (mu_x, mu_y)]
    else:
        raise ValueError(f"style = {style!r}: use 'hooke-history' or 'granular'")

    w = sim.wall_pos
    pad = 4.0 * float(sim.radius.max())
    small = float(sim.radius.min())
    lines = ["LAMMPS data file: dem-lab reference scene", "", f"{sim.n} atoms", "2 atom types",
             f"{w[0] - pad:.12g} {w[1] + pad:.12g} xlo xhi", f"{w[2] - pad:.12g} {w[3] + pad:.12g} ylo yhi",
             f"{-small:.12g} {small:.12g} zlo zhi", "", "Atoms # sphere", ""]
    rho_sphere = 1000.0  # placeholder, replaced by set density/disc
    for k in range(sim.n):
        typ = 1 if sim.radius[k] <= small * (1 + 1e-9) else 2
        lines.append(f"{k + 1} {typ} {2 * sim.radius[k]:.12g} {rho_sphere} {sim.pos[k, 0]:.15g} {sim.pos[k, 1]:.15g} 0")
    lines += ["", "Velocities", ""]
    for k in range(sim.n):
        lines.append(f"{k + 1} {sim.vel[k, 0]:.15g} {sim.vel[k, 1]:.15g} 0 0 0 {sim.omega[k]:.15g}")
    (folder / "data.discs").write_text("\n".join(lines) + "\n")
    runs = "\n".join(f"run {steps}" for _ in range(repeat))
    script = f"""# dem-lab reference scene as a LAMMPS 2D granular run ({style})
units si
dimension 2
atom_style sphere
boundary f f p
newton off
comm_modify vel yes
read_data data.discs
set group all density/disc {mat.density * mat.thickness:.10g}
neighbor {sim.skin:.10g} bin
neigh_modify delay 0 every 1 check yes
{pair}
timestep {sim.dt:.10g}
fix integ all nve/sphere
fix xw all wall/gran {walls[0]} xplane {w[0]:.15g} {w[1]:.15g}
fix yw all wall/gran {walls[1]} yplane {w[2]:.15g} {w[3]:.15g}
fix twod all enforce2d
thermo_style custom step atoms ke
thermo {steps}
run 0
{runs}
"""
    path = folder / "in.discs"
    path.write_text(script)
    return path, mapping


def run_lammps(lmp: str, input_path: Path) -> tuple[list[float], str]:
    """Run LAMMPS serially; return the loop times (s) of the timed runs and the screen text."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([lmp, "-in", input_path.name, "-log", "log.lammps", "-nocite"], cwd=input_path.parent,
                          env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"LAMMPS failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-2000:]}")
    loops = [float(x) for x in re.findall(r"Loop time of ([0-9.eE+-]+) on 1 procs for", proc.stdout)]
    return loops[1:], proc.stdout  # the first is "run 0" (setup only)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=kernel.DEFAULT_N)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--style", choices=["hooke-history", "granular", "both"], default="both")
    ap.add_argument("--out", default=str(Path(__file__).with_name("results") / "lammps_compare.json"))
    ap.add_argument("--keep", default=None, help="keep the LAMMPS input and log in this folder")
    args = ap.parse_args(argv)

    lmp = lammps_executable()
    sim = kernel.reference_state(n=args.n)
    result = {"particles": sim.n, "steps": args.steps, "repeat": args.repeat, "dt_s": sim.dt,
              "contacts": len(sim.active_pairs()), "lammps": lmp, **machine_info()}
    kernel.first_call_seconds()
    ours = kernel.time_steps(kernel.reference_state(n=args.n), args.steps, args.repeat)
    result["ours_seconds"] = ours
    result["ours_particle_steps_per_s"] = sim.n * args.steps / statistics.median(ours)
    print(f"dem-lab kernel : {result['ours_particle_steps_per_s'] / 1e6:.2f} M particle-steps/s "
          f"({sim.n} discs x {args.steps} steps, median of {args.repeat})")
    styles = ["hooke-history", "granular"] if args.style == "both" else [args.style]
    if lmp is None:
        result["lammps_note"] = "no lmp / lmp_serial on PATH: LAMMPS not run (apt-get install lammps)"
        print(result["lammps_note"])
        # our side still writes the LAMMPS inputs it would run (kept with --keep) and their parameter mapping
        for style in styles:
            with tempfile.TemporaryDirectory() as tmp:
                folder = Path(args.keep) / style if args.keep else Path(tmp)
                folder.mkdir(parents=True, exist_ok=True)
                result[style] = {"mapping": write_lammps_input(sim, args.steps, args.repeat, folder, style)[1]}
    else:
        version = subprocess.run([lmp, "-h"], capture_output=True, text=True).stdout.splitlines()
        result["lammps_version"] = next((v.strip() for v in version if v.strip().startswith("Large-scale")
                                         or re.search(r"\d{1,2} \w{3} \d{4}", v)), "")
        for style in styles:
            with tempfile.TemporaryDirectory() as tmp:
                folder = Path(args.keep) / style if args.keep else Path(tmp)
                folder.mkdir(parents=True, exist_ok=True)
                path, mapping = write_lammps_input(sim, args.steps, args.repeat, folder, style)
                loops, _ = run_lammps(lmp, path)
            rate = sim.n * args.steps / statistics.median(loops)
            # time ours again right after, so that both sides see the same machine state
            ours2 = kernel.time_steps(kernel.reference_state(n=args.n), args.steps, args.repeat)
            ours_rate = sim.n * args.steps / statistics.median(ours + ours2)
            best = min(ours + ours2) / min(loops)
            result[style] = {"lammps_seconds": loops, "lammps_particle_steps_per_s": rate,
                             "ours_seconds_after": ours2, "ours_particle_steps_per_s": ours_rate,
                             "ratio_ours_over_lammps": ours_rate / rate,
                             "ratio_ours_over_lammps_best_of_runs": 1.0 / best, "mapping": mapping}
            print(f"LAMMPS {style:13s}: {rate / 1e6:.2f} M particle-steps/s -> ratio ours / LAMMPS = "
                  f"{ours_rate / rate:.2f} (medians; best runs {1.0 / best:.2f})")
        result["ratio_ours_over_lammps"] = result[styles[0]]["ratio_ours_over_lammps"]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2, default=float) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
