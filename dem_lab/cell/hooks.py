"""User hooks of a cell: code run on every record or every n DEM steps (as Yade's ``PyRunner``).

``TriaxialCell(..., on_record=fn)`` calls ``fn(view)`` after each record is appended;
``every_n_steps=(n, fn)`` calls ``fn(view)`` at the first servo update at or after each multiple
of ``n`` DEM steps (the step count of the simulation, which runs on across stages). The servo
loop runs the DEM in chunks of ``Fidelity.servo_interval`` steps and the hooks run between
chunks, so a hook never changes how the simulation is stepped: results are bit-identical with
and without hooks. ``every_n_steps`` therefore runs at most once per servo update, late by less
than one servo interval (exactly on the multiples when ``n`` is a multiple of the interval).

A hook sees a :class:`CellView`: copies of the state, taken when the hook is called, that cannot
be written (docs/results.md, "Hooks"). An exception in a hook stops the stage; the cell raises
``HookError`` (``triaxial.py``) with the records up to then kept. Hooks are not saved into a
cell's file (functions cannot be); ``TriaxialCell.restore`` takes them again.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from .. import bounds
from .records import RECORD_VARS, STRING_VARS

#: the numeric scalars of a record (units in ``records.RECORD_VARS``), as :attr:`CellView.record` holds them
RECORD_NUMBERS = tuple(name for name in RECORD_VARS if name not in STRING_VARS)


@dataclass(frozen=True)
class CellView:
    """What a hook sees of a cell at one step; nothing in it can be written.

    ``step`` (DEM step count), ``time`` (s, simulated, as the records' ``time``), ``stage`` (kind)
    and ``stage_index`` of the stage running; ``record``: the latest record (of any stage; empty
    before the first) as a read-only mapping of its numeric values to floats, in the units of
    docs/results.md (stresses kPa, strains 1, ``P_s`` N, suction kPa); and copies, not writeable,
    of the disc ``positions`` (n, 2) m, ``velocities`` (n, 2) m/s, ``omega`` (n,) rad/s, ``radii``
    (n,) m, ``wall_pos`` [left, right, bottom, top] m (a periodic cell: its rectangle ``[0, h_xx, 0, h_yy]``,
    the positions not wrapped into it) and the touching particle pairs ``contact_i``,
    ``contact_j`` with their normal force ``contact_fn = N + P_s`` (N, seed Eq. 7) and tangential
    force ``contact_ft`` (N) after the last step (no contacts before the cell's first step).
    """

    step: int
    time: float
    stage: str
    stage_index: int
    record: Mapping[str, float]
    positions: np.ndarray
    velocities: np.ndarray
    omega: np.ndarray
    radii: np.ndarray
    wall_pos: np.ndarray
    contact_i: np.ndarray
    contact_j: np.ndarray
    contact_fn: np.ndarray
    contact_ft: np.ndarray


def _read_only_copy(a) -> np.ndarray:
    out = np.array(a, copy=True)
    out.flags.writeable = False
    return out


def cell_view(cell) -> CellView:
    """The :class:`CellView` of ``cell`` now (reads the cell, changes nothing)."""
    sim = cell.sim
    rows = cell.records.rows
    record = {name: float(rows[-1][name]) for name in RECORD_NUMBERS} if rows else {}
    c = sim.contacts
    act = sim.active_pairs()
    return CellView(
        step=int(sim.step_count), time=float(sim.time), stage=getattr(cell, "_stage", ""),
        stage_index=int(cell.stage_index), record=MappingProxyType(record),
        **{name: _read_only_copy(a) for name, a in (
            ("positions", sim.pos), ("velocities", sim.vel), ("omega", sim.omega), ("radii", sim.radius),
            ("wall_pos", cell.measure.box()), ("contact_i", c.pair_i[act]), ("contact_j", c.pair_j[act]),
            ("contact_fn", c.pair_fn[act] + sim.p_s), ("contact_ft", c.pair_ft[act]))})


def hook_name(fn) -> str:
    """How an error message names a hook: its qualified name, else its repr."""
    return getattr(fn, "__qualname__", None) or repr(fn)


def check_hook(name: str, fn):
    """``fn`` if it is None or callable; else :class:`~dem_lab.bounds.InputError` naming ``name``."""
    if fn is not None and not callable(fn):
        raise bounds.InputError(f"{name} = {fn!r}: must be a callable taking the cell's view (or None)")
    return fn


def check_every_n_steps(value):
    """``(n, fn)`` with ``n`` an integer number of DEM steps in ``bounds.STEPS`` and ``fn`` callable,
    or None; returns ``(n, fn)`` (``(None, None)`` for None)."""
    if value is None:
        return None, None
    if isinstance(value, (str, bytes)) or not isinstance(value, (tuple, list)) or len(value) != 2:
        raise bounds.InputError(f"every_n_steps = {value!r}: must be a pair (n, callable): n DEM steps "
                                f"{bounds.STEPS.range_text()} and the hook to call (or None)")
    n, fn = value
    n = bounds.STEPS.check("every_n_steps n (DEM steps)", n)
    if fn is None or not callable(fn):
        raise bounds.InputError(f"every_n_steps hook = {fn!r}: must be a callable taking the cell's view")
    return n, fn


class Hooks:
    """A cell's hooks: ``on_record`` and ``every_n_steps`` (checked), and when the latter is due.

    ``step_count`` is the simulation's step count when the hooks are attached: the multiples of
    ``n`` up to it count as passed, so a restored cell runs ``every_n_steps`` at the steps the
    original would have.
    """

    def __init__(self, on_record=None, every_n_steps=None, step_count: int = 0):
        self.on_record = check_hook("on_record", on_record)
        self.every_n, self.every_fn = check_every_n_steps(every_n_steps)
        self._passed = step_count // self.every_n if self.every_n else 0

    def every_due(self, step_count: int) -> bool:
        """True (once) when ``step_count`` has reached a multiple of ``n`` not yet passed."""
        if self.every_fn is None:
            return False
        k = step_count // self.every_n
        if k <= self._passed:
            return False
        self._passed = k
        return True
