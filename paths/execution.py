"""One test of a programme, run in a worker (or the scheduling process): open or restore its cell, run its
stages, write its result file (``paths.runner``'s module docstring: checkpoints and atomic writes)."""

from __future__ import annotations

import json
import time
import traceback
from pathlib import Path

import numpy as np

from dem_lab import stages

from .manifest import now

CHECKPOINTS = "checkpoints"
BOND_STAGES = stages.BOND_STAGES   # stages of TriaxialCell that set the bond


def run_stage(cell, kind: str, kwargs: dict, check=None):
    """Run one stage of ``cell`` through its step requests (``TriaxialCell.stage_steps``) with the
    cell's stage driver (``dem_lab.cell.batch.drive``), calling ``check()`` before each DEM step
    call: a stop request ends the stage there, between two calls."""
    from dem_lab.cell.batch import drive

    return drive(cell, cell.stage_steps(kind, **kwargs), check)


def run_test(task: dict, emit=None, check=None) -> dict:
    """Run (or continue from its checkpoint) one test; returns a summary, never raises for a
    failing test (``status`` is ``done`` or ``failed`` with the error). ``emit`` receives
    progress messages ``("start", id, first_stage, n)``, ``("stage", id, k, n, label)``;
    ``check()`` is called between DEM step calls (:func:`run_stage`) and may raise to stop."""
    from dem_lab.cell.persistence import saved_dataset, write_atomic

    emit = emit or (lambda msg: None)
    tid, stages = task["test_id"], task["stages"]
    out = Path(task["out"])
    ckpt = out / CHECKPOINTS / f"{tid}.nc"
    t0, start, k = time.perf_counter(), 0, 0
    try:
        cell, start = _open_cell(task, ckpt)
        emit(("start", tid, start, len(stages)))
        for k in range(start, len(stages)):
            kind, kwargs, label = stages[k]
            emit(("stage", tid, k, len(stages), label))
            run_stage(cell, kind, kwargs, check)
            if cell.stage_index != k:
                raise RuntimeError(f"the cell counted stage {cell.stage_index} where the programme is at stage {k}")
        k = len(stages)
        ds = saved_dataset(cell)   # the result holds the full state: any result file restarts
        ds.attrs.update(result_attrs(ds, task))
        write_atomic(ds, out / f"{tid}.nc")
        ckpt.unlink(missing_ok=True)
        return {"test_id": tid, "status": "done", "stages_done": k, "resumed_from": start,
                "seconds": time.perf_counter() - t0, "steps": int(ds["step"].values[-1])}
    except Exception as exc:  # noqa: BLE001 - a failing test is recorded, the programme goes on
        return {"test_id": tid, "status": "failed", "stages_done": k, "resumed_from": start,
                "seconds": time.perf_counter() - t0,
                "error": f"stage {k} ({stages[k][2] if k < len(stages) else 'writing results'}): "
                         f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=-6)}


def _open_cell(task: dict, ckpt: Path):
    """The test's cell: restored from a checkpoint that closes a stage of this test, else new."""
    from dem_lab.cell import Fidelity, SuctionModel, TriaxialCell
    from dem_lab.core import Material
    from dem_lab.specimen import Specimen

    kinds = [s[0] for s in task["stages"]]
    if ckpt.exists():
        try:
            cell = TriaxialCell.restore(ckpt, autosave=ckpt, progress=False)
            ds = cell.results
            last = int(cell.stage_index)
            closed = ds.sizes["record"] > 0 and int(ds["end_of_stage"].values[-1]) == 1 \
                and int(ds["stage_index"].values[-1]) == last
            ran = [str(ds["stage"].values[ds["stage_index"].values == i][0]) for i in range(last + 1)]
            if closed and last < len(kinds) and ran == kinds[: last + 1]:
                return cell, last + 1
        except Exception:  # noqa: BLE001 - an unreadable checkpoint only costs a restart
            pass
        ckpt.unlink(missing_ok=True)
    sp = task["specimen"]
    spec = Specimen.paper(**specimen_recipe(sp, sp["seed"]))
    sm = task["suction_model"]
    cell = TriaxialCell(spec, Material(**task["material"]), Fidelity(**task["fidelity"]),
                        SuctionModel(sm["a"], sm["b"]), task["track_void_ratio"], autosave=ckpt, progress=False,
                        stage_duration=task.get("stage_duration"))
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    return cell, 0


def result_attrs(ds, task: dict) -> dict:
    """The attrs a programme adds to a result file (docs/results.md): test_id, programme, scale,
    figures, path, initial_P_s (N), wet_p (kPa) or wet_stress_ratio; measured when the programme
    could not know them (suction mode, wetting after a shear stage)."""
    a = task["attrs"]
    stage = ds["stage"].values.astype(str)
    out = {"test_id": task["test_id"], "programme": task["programme"], "programme_file": task["programme_file"],
           "scale": task["scale"], "figures": a["figures"], "path": a["path"],
           "test_json": task["test_json"], "sweep_json": json.dumps(task["sweep"]),
           "title": f"dem-lab programme {task['programme']}, test {task['test_id']}",
           "history": f"{now()} dem-lab run {task['programme_file']} --scale {task['scale']}: test "
                      f"{task['test_id']}\n{ds.attrs.get('history', '')}".rstrip()}
    if a.get("description"):
        out["description"] = a["description"]
    for key in ("replicate", "replicates", "replicate_of"):
        if key in a:
            out[key] = a[key]
    out["stage_control"] = "equilibrium" if a.get("stage_duration", "equilibrium") == "equilibrium" \
        else f"duration {a['stage_duration']:g} s"
    initial = a.get("initial_P_s")
    if initial is None:
        bonded = np.flatnonzero(np.isin(stage, BOND_STAGES))
        initial = float(ds["P_s"].values[bonded[0]]) if bonded.size else 0.0
    out["initial_P_s"] = float(initial)
    wet = np.flatnonzero(stage == "wet")
    if wet.size:
        before = max(int(wet[0]) - 1, 0)
        if a["path"] == "isotropic":
            out["wet_p"] = float(a["wet_p"] if a.get("wet_p") is not None else ds["p"].values[before])
        else:
            r = a.get("wet_stress_ratio")
            out["wet_stress_ratio"] = float(r if r is not None else ds["stress_ratio"].values[before])
    return out


def specimen_recipe(sp: dict, seed: int) -> dict:
    """The ``Specimen.paper`` arguments of a programme's specimen dict ``sp`` for ``seed``."""
    out = {"n": sp["n"], "seed": seed, "e0": sp["e0"], "boundary": sp.get("boundary", "walls")}
    out.update({k: sp[k] for k in ("preparation", "compaction_friction_deg", "compaction_P_s") if k in sp})
    return out


#: the stages :func:`warm_up` runs: every loop a stage can take (the compiled servo loop to a target and at
#: a constant rate, the Python loop of strain-controlled shear)
WARM_UP_STAGES = (("set_suction", {"suction": 50.0}), ("compress", {"p": 20.0}),
                  ("compress", {"p": 30.0, "inertial_number": 1e-2}),
                  ("hold", {"stress_ratio": 1.2, "path": "constant_p"}), ("wet", {"increments": 1}),
                  ("shear", {"path": "constant_p", "axial_strain": 0.001}))


def warm_up(check=None, boundary: str = "walls") -> None:
    """Compile (or load from the on-disk cache) every kernel the stages use, on an 80-disc cell of
    ``boundary``, so that the worker processes started after it only load them: two processes
    compiling one kernel at once can leave Numba's cache corrupt, and every later run that loads
    it crashes (docs/programmes.md, "Running, checkpoints, resume").

    Each stage is tried on its own: one that cannot finish on this small cell (its step cap) has
    compiled its kernels all the same, and the stages after it still run. The plain step kernel
    (``Simulation.run``: strain-controlled stages, the steps after a contact table grows) is run
    last whatever the stages did."""
    from dem_lab.cell import Fidelity, TriaxialCell
    from dem_lab.specimen import Specimen

    cell = TriaxialCell(Specimen.generate(n=80, seed=0, boundary=boundary),
                        fidelity=Fidelity.quick(max_stage_steps=20_000), progress=False)
    for kind, kwargs in WARM_UP_STAGES:
        try:
            run_stage(cell, kind, kwargs, check)
        except Exception:  # noqa: BLE001 - only the compilation matters here (a stop request is no Exception)
            pass
    cell.sim.run(1)

