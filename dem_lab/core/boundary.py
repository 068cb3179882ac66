"""The boundary of a simulation, picked when the step kernel compiles: four walls or a periodic cell.

The step kernel (``stepping.run_steps``, its parallel pass ``parallel.step_ranges`` and the batch)
takes the boundary as one tuple: the walls (``state.WALL_FIELDS``, module ``walls``) or the
periodic cell (``state.CELL_FIELDS``, module ``periodic``). Both modules implement the same roles,
and each function here calls the one of the boundary's kind. Numba picks it from the tuple's type
when it compiles the kernel (``numba.extending.overload``), so each kind's kernel holds only its own
code; the walls' kernel is the one it was before the cell existed.

The roles, each called with the boundary tuple first:

* :func:`start_call` ``(bound, discs, contacts, skin, dt) -> side``: the working arrays of one kernel
  call (a tuple of arrays: it crosses the parallel pass);
* :func:`rebuild_pairs` ``(bound, discs, contacts, skin, n_pairs) -> (count, status)``: a new Verlet list;
* :func:`before_pass` ``(bound, side, discs, skin, dt, rebuilt)``: what a step's pass needs;
* :func:`pair_frame` ``(bound, side)``: what every pair reads besides the discs (``None`` between
  walls: ``contact_law.pair_contact``);
* :func:`advance` ``(bound, side, discs, contacts, wall_law, dt, alpha, lo, hi)``: the disc pass of a
  range, ``integrator.advance_range`` or ``integrator.advance_cell_range``;
* :func:`after_pass` ``(bound, side, discs, contacts, plan, blk, step, skin) -> (escaped, limit)``.
"""

from __future__ import annotations

from numba.core import types
from numba.extending import overload

from . import integrator, periodic, walls
from .state import CELL_FIELDS


def is_periodic(bound) -> bool:
    """Whether the Numba type ``bound`` is a periodic cell's tuple (``state.CELL_FIELDS``: its first
    field, the cell shape, is the one 2D array a boundary tuple starts with)."""
    return (isinstance(bound, types.BaseTuple) and len(bound) == len(CELL_FIELDS)
            and isinstance(bound[0], types.Array) and bound[0].ndim == 2)


def _pick(bound, walled, cell):
    """The Python source of the role for ``bound``: Numba inlines it into the kernel that calls the role
    (compiled with that kernel's options)."""
    return (cell if is_periodic(bound) else walled).py_func


# Each role: a Python stub (the name the kernels call) and its overload, inlined into the caller so that
# a role costs no call of its own (a call passing these tuples costs some 10 % of a step of 150 discs).
def start_call(bound, discs, contacts, skin, dt):
    """The working arrays of one kernel call."""


@overload(start_call, inline="always")
def _start_call(bound, discs, contacts, skin, dt):
    return _pick(bound, walls.start_call, periodic.start_call)


def rebuild_pairs(bound, discs, contacts, skin, n_pairs):
    """A new Verlet list: ``(count, status)``."""


@overload(rebuild_pairs, inline="always")
def _rebuild_pairs(bound, discs, contacts, skin, n_pairs):
    return _pick(bound, walls.rebuild_pairs, periodic.rebuild_pairs)


def before_pass(bound, side, discs, skin, dt, rebuilt):
    """What a step's pass needs, before it."""


@overload(before_pass, inline="always")
def _before_pass(bound, side, discs, skin, dt, rebuilt):
    return _pick(bound, walls.before_pass, periodic.before_pass)


def pair_frame(bound, side):
    """What every pair reads besides the discs (``None`` between walls)."""


@overload(pair_frame, inline="always")
def _pair_frame(bound, side):
    return _pick(bound, walls.pair_frame, periodic.pair_frame)


def advance(bound, side, discs, contacts, wall_law, dt, alpha, lo, hi):
    """The disc pass of a range of discs."""


@overload(advance, inline="always")
def _advance(bound, side, discs, contacts, wall_law, dt, alpha, lo, hi):
    return _pick(bound, integrator.advance_range, integrator.advance_cell_range)


def after_pass(bound, side, discs, contacts, plan, blk, step, skin):
    """After the pass: ``(escaped, limit)``."""


@overload(after_pass, inline="always")
def _after_pass(bound, side, discs, contacts, plan, blk, step, skin):
    return _pick(bound, walls.after_pass, periodic.after_pass)
