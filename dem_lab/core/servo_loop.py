"""The compiled servo loop: many servo intervals of a stress-controlled stage in one kernel call.

A stress-controlled stage (``cell.stage_loop.StageLoop._servo_to_target``: compress, load, hold, a wetting
increment) repeats, every ``servo_interval`` DEM steps: read the servo stresses, test whether the stage
has ended, set the boundary's speeds by the servo law, step. A constant-rate isotropic compression
(``TriaxialCell.compress(inertial_number=...)``, ``ctl_i[MODE] = MODE_RATE``) repeats the same with the
speeds of a constant strain rate and the end test of a running mean of the mean stress.
:func:`servo_loop` runs that loop in Numba and returns to Python only when a record or a hook is due
(``ctl_i[DUE]``), when the stage ends (``OUT_STOP``, reason code in ``counts[REASON]``), at the step cap
(``OUT_CAP``) or when the DEM reports a status (``OUT_STATUS``; ``info`` as ``stepping.step_loop``
leaves it, which Python books with ``Simulation.account``: a contact table that overflowed grows there
and the interval is finished).

It computes what the Python loop computes, in the same order of operations, so that both give the same
bits (the cell's Python loop stays the reference; ``tests/test_servo_loop.py``):

* the servo reading: between walls the elastic wall stresses (``measure.wall_overlap_sums`` times
  ``k'_N t``, over the wall length and thickness: ``servo.wall_stresses``); in a periodic cell the
  Love-Weber stress of the elastic contact forces (``measure.elastic_cell_sums``) over the cell's
  area, ``det h`` computed as NumPy does (``exp(log h_xx + log h_yy)`` for the diagonal cells the
  servo keeps, ``numpy.linalg.det`` going through ``slogdet``);
* the stop tests of ``cell.equilibrium`` (at target; unbalanced force ratio, its normal-force sum in
  NumPy's pairwise order, :func:`pairwise_sum`; the axial rest gap) and of a hold (the time the
  stresses first reached the target, then ``duration`` or ``duration_off_target``);
* the servo law of ``cell.servo.WallServo.inward_speeds`` (PI with anti-windup, inertial-number rate
  cap, smoothing) and its boundary form (``WallServo.update``, ``PeriodicServo.update``);
* for a constant-rate compression, ``strain_isotropic`` of either servo and the stop test of
  ``TriaxialCell._compress_at_rate``: the mean of the last ``ctl_i[WINDOW]`` readings of
  ``0.5 (sigma1 + sigma3)`` (``cell.servo.RunningMean``: summed oldest first, as Python's ``sum`` of
  its deque), kept in ``state[WINDOW0:]`` across calls, at least the target ``p``.

:func:`run_loops` runs the loops of several simulations (the cells of a vector env) at once on OS threads,
as ``core.batch`` steps several simulations: the kernel releases the GIL, each loop stops on its own
criterion, and each simulation's bits are those of its loop run alone.

The kernel is compiled without ``fastmath`` (``jit.kernel(fastmath=False)``): a fused multiply-add
would round differently from Python. The kernels it calls (``stepping.step_loop``, the sums of
``measure``) keep their own options, as when Python calls them.
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np
from numba.extending import overload

from . import parallel
from .batch import _pool
from .boundary import is_periodic
from .contact_law import PairLaw
from .jit import kernel
from .measure import contact_network, elastic_cell_sums, unbalanced_force_sum, wall_overlap_sums
from .periodic import new_frame
from .simulation import SimulationError, serial_kernel
from .status import STATUS_OK
from .stepping import step_loop
from .walls import BOTTOM, LEFT, RIGHT, TOP, WALL_AXIS, WALL_SIDE, WallLaw

#: what :func:`servo_loop` returns
OUT_INTERVAL, OUT_STOP, OUT_CAP, OUT_STATUS = 0, 1, 2, 3
#: end reasons by code (``counts[REASON]``); 0: none
REASONS = ("", "equilibrium", "duration", "duration_off_target", "stress")
#: the code of a constant-rate stage's end (its running mean reached the target)
STRESS_REACHED = REASONS.index("stress")
#: ``counts``: step count, rebuilds, the list must be built, the end reason's code, readings in the window
STEP, REBUILDS, NEEDS_BUILD, REASON, FILLED = 0, 1, 2, 3, 4
#: ``state``: time (s), the servo's integral terms (lateral, axial; m/s), the time the target was reached,
#: then the running-mean window of a constant-rate stage (``ctl_i[WINDOW]`` values from ``WINDOW0``)
TIME, V_INT_LATERAL, V_INT_AXIAL, REACHED, WINDOW0 = 0, 1, 2, 3, 4
#: ``ctl_i``: DEM steps per servo interval, the stage's first step, its step cap, the step a record or
#: hook is due at (return there), orientation bins of the contact sums, the mode, the window's length
INTERVAL, STEPS0, MAX_STEPS, DUE, N_BINS, MODE, WINDOW = 0, 1, 2, 3, 4, 5, 6
#: ``ctl_i[MODE]``: stress control to the target, or both axes at the strain rate ``ctl_f[RATE]``
MODE_SERVO, MODE_RATE = 0, 1
#: ``ctl_f`` slot of the constant strain rate (1/s) of ``MODE_RATE``
RATE = 16
#: the servo law's constants, here so that the compiled and the Python loop (``cell.servo``) share one value
P_REF_FLOOR = 1e3  # Pa: the rate cap never assumes less than 1 kPa of confinement
SMOOTHING = 0.5  # weight of the new command in the applied wall speed (the rest: the old speed)


@kernel(fastmath=False)
def py_max(a, b):
    """Python's ``max(a, b)``: ``a`` unless ``b > a``."""
    return b if b > a else a


@kernel(fastmath=False)
def py_min(a, b):
    """Python's ``min(a, b)``: ``a`` unless ``b < a``."""
    return b if b < a else a


@kernel(fastmath=False)
def block_sum(a, lo, n):
    """The sum of ``a[lo:lo + n]``, ``n <= 128``, in the order of NumPy's pairwise sum (:func:`pairwise_sum`):
    below 8 values one after another; else eight partial sums combined as
    ``((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))``, then the rest one after another."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r = np.empty(8)
    for j in range(8):
        r[j] = a[lo + j]
    i = 8
    while i < n - n % 8:
        for j in range(8):
            r[j] += a[lo + i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@kernel(fastmath=False)
def half(n):
    """The length of the first half of a pairwise sum of ``n`` values: ``n // 2`` less its rest modulo 8."""
    n2 = n // 2
    return n2 - n2 % 8


@kernel(fastmath=False)
def pairwise_sum(a, lo, n):
    """The sum of ``a[lo:lo + n]`` in the order of NumPy's ``arr.sum()`` of a contiguous float64 array
    (``pairwise_sum`` of numpy/_core/src/umath/loops_utils.h.src): up to 128 values :func:`block_sum`,
    above that the sums of the two halves (the first :func:`half` long) added. The recursion runs on
    an explicit stack (Numba's cache cannot hold a recursive kernel): per level the range, the stage
    (0 new, 1 left half pending, 2 right half pending) and the left half's sum."""
    if n <= 128:
        return block_sum(a, lo, n)
    los = np.zeros(64, dtype=np.int64)
    ns = np.zeros(64, dtype=np.int64)
    stage = np.zeros(64, dtype=np.int64)
    left = np.zeros(64)
    top = 0
    los[0] = lo
    ns[0] = n
    while True:
        if ns[top] > 128:  # split: the left half first
            stage[top] = 1
            los[top + 1] = los[top]
            ns[top + 1] = half(ns[top])
            top += 1
            continue
        v = block_sum(a, los[top], ns[top])
        top -= 1
        while stage[top] == 2:  # both halves done: hand the sum to the level above
            v = left[top] + v
            if top == 0:
                return v
            top -= 1
        left[top] = v  # the left half done: the right half next
        stage[top] = 2
        n2 = half(ns[top])
        los[top + 1] = los[top] + n2
        ns[top + 1] = ns[top] - n2
        top += 1


@kernel(fastmath=False)
def unbalanced_ratio(force, pair_fn, n_pairs):
    """``CellMeasurements.unbalanced``: mean ``|F_net|`` over discs / mean normal force of the touching
    pairs (inf when none)."""
    n_touching = 0
    for k in range(n_pairs):
        if pair_fn[k] != 0.0:
            n_touching += 1
    if n_touching == 0:
        return math.inf
    return unbalanced_force_sum(force) / force.shape[0] / (pairwise_sum(pair_fn, 0, n_pairs) / n_touching)


@kernel(fastmath=False)
def servo_speed(sigma_target, sigma, wall_length, axis_length, thickness, modulus, wall_damping, gain,
                interval_time, v_max, v_integral, integral_gain):
    """Inward speed (m/s) of one wall under the stress servo law (``cell.servo``'s module docstring);
    returns ``(v, v_integral)``. The one implementation of the law: the compiled loop calls it here, the
    Python loop (``cell.servo.WallServo``) from Python.

    ``wall_damping`` is ``C`` (N s/m), the summed normal dashpot of the wall's contacts.
    ``v_integral`` is the integral term: it accumulates ``integral_gain * u`` per update so a wall
    that must keep moving (lateral walls in strain-controlled shear) does so without a standing
    stress error; it is clipped to ``v_max`` (anti-windup).
    """
    d_force = (sigma_target - sigma) * wall_length * thickness
    stiffness = 2.0 * modulus * wall_length * thickness / axis_length
    u = d_force / (stiffness * interval_time + wall_damping)
    if u * v_integral < 0.0:
        # the error has changed sign: unwind the integral fast instead of overshooting
        v_integral *= 0.5
    v_integral = py_min(py_max(v_integral + integral_gain * u, -v_max), v_max)
    return py_min(py_max(gain * u + v_integral, -v_max), v_max), v_integral


@kernel(fastmath=False)
def inward_speeds(ctl_f, state, width, height, damping3, damping1, prev3, prev1, s1, s3):
    """``WallServo.inward_speeds`` under stress control of both axes (``lateral = ("sigma3", s3*)``):
    the inward speeds ``(v3, v1)`` (m/s); the integral terms in ``state`` move on."""
    s1t, s3t, t, modulus, gain, ki = ctl_f[0], ctl_f[1], ctl_f[5], ctl_f[6], ctl_f[8], ctl_f[9]
    inertial, rho, d_mean, interval_time = ctl_f[10], ctl_f[11], ctl_f[12], ctl_f[13]
    p_ref = 1e3 * py_min(0.5 * (s1 + s3), 0.5 * (s1t + s3t))
    rate_cap = inertial * math.sqrt(py_max(p_ref, P_REF_FLOOR) / rho) / d_mean
    v3, state[V_INT_LATERAL] = servo_speed(s3t * 1e3, s3 * 1e3, height, width, t, modulus, damping3, gain,
                                           interval_time, rate_cap * width / 2, state[V_INT_LATERAL], ki)
    v3 = SMOOTHING * v3 + (1.0 - SMOOTHING) * prev3
    v1, state[V_INT_AXIAL] = servo_speed(s1t * 1e3, s1 * 1e3, width, height, t, modulus, damping1, gain,
                                         interval_time, rate_cap * height / 2, state[V_INT_AXIAL], ki)
    v1 = SMOOTHING * v1 + (1.0 - SMOOTHING) * prev1
    return v3, v1


# -- what each boundary does its own way (picked when the kernel compiles, as core.boundary's roles) --------
def reading(bound, discs, contacts, law, ctl_f, dt):
    """The servo reading ``(sigma1, sigma3)`` (kPa) and the contacts whose dashpots the servo counts
    on a lateral and an axial side: ``(s1, s3, n_lateral, n_axial)``."""


def rest_gap(bound, discs, contacts, law, ctl_f, dt, n_bins, s1):
    """``axial_rest_gap`` (kPa) of the boundary's measurements, with ``s1`` the servo reading of this step."""


def sides(bound):
    """``(width, height)`` (m) of the specimen."""


def previous_speeds(bound, width, height):
    """The inward speeds ``(v3, v1)`` (m/s) the boundary moves at now."""


def set_speeds(bound, v3, v1, width, height):
    """Move the boundary at the inward speeds ``(v3, v1)`` (m/s)."""


def set_isotropic(bound, rate, width, height):
    """Compress both axes at the strain rate ``rate`` (1/s): ``strain_isotropic`` of the boundary's servo."""


@kernel(fastmath=False)
def _cell_area(h):
    # numpy.linalg.det of a diagonal 2 x 2 matrix with a positive diagonal: exp of the summed logs (slogdet)
    return math.exp((0.0 + math.log(h[0, 0])) + math.log(h[1, 1]))


def _cell_reading(bound, discs, contacts, law, ctl_f, dt):
    frame = new_frame(bound[0], bound[1], dt, ctl_f[14])
    lw, across = elastic_cell_sums(discs[0], discs[3], contacts[0], contacts[1], contacts[2], contacts[5][0], law,
                                   frame)
    area_t = _cell_area(bound[0]) * ctl_f[5]
    return -lw[3] / area_t / 1e3, -lw[0] / area_t / 1e3, across[0], across[1]


def _wall_reading(bound, discs, contacts, law, ctl_f, dt):
    wall_pos = bound[0]
    overlaps = wall_overlap_sums(discs[0], discs[3], wall_pos, bound[2], bound[3])
    load_factor, t = ctl_f[15], ctl_f[5]
    width = wall_pos[RIGHT] - wall_pos[LEFT]
    height = wall_pos[TOP] - wall_pos[BOTTOM]
    s1 = 0.5 * (load_factor * overlaps[BOTTOM] + load_factor * overlaps[TOP]) / (width * t)
    s3 = 0.5 * (load_factor * overlaps[LEFT] + load_factor * overlaps[RIGHT]) / (height * t)
    nc = bound[6]
    return s1 / 1e3, s3 / 1e3, py_min(nc[LEFT], nc[RIGHT]), py_min(nc[BOTTOM], nc[TOP])


def _cell_rest_gap(bound, discs, contacts, law, ctl_f, dt, n_bins, s1):
    frame = new_frame(bound[0], bound[1], dt, ctl_f[14])
    sums = contact_network(discs[0], discs[3], contacts[0], contacts[1], contacts[3], contacts[4], contacts[5][0],
                           contacts[7], contacts[8], WALL_AXIS, WALL_SIDE, np.zeros(4), law, n_bins, frame)
    area_t = _cell_area(bound[0]) * ctl_f[5]
    return abs(-sums[5][3] / area_t / 1e3 - s1)


def _wall_rest_gap(bound, discs, contacts, law, ctl_f, dt, n_bins, s1):
    wall_pos, t = bound[0], ctl_f[5]
    sums = contact_network(discs[0], discs[3], contacts[0], contacts[1], contacts[3], contacts[4], contacts[5][0],
                           contacts[7], contacts[8], bound[2], bound[3], wall_pos, law, n_bins)
    width = wall_pos[RIGHT] - wall_pos[LEFT]
    height = wall_pos[TOP] - wall_pos[BOTTOM]
    c1 = -sums[5][3] / (width * height * t) / 1e3
    load = bound[4]
    return abs(c1 - 0.5 * (load[BOTTOM] + load[TOP]) / (width * t) / 1e3)


def _cell_sides(bound):
    return bound[0][0, 0], bound[0][1, 1]


def _wall_sides(bound):
    w = bound[0]
    return w[RIGHT] - w[LEFT], w[TOP] - w[BOTTOM]


def _cell_previous(bound, width, height):
    grad = bound[1]
    return 0.5 * -grad[0, 0] * width, 0.5 * -grad[1, 1] * height


def _wall_previous(bound, width, height):
    return bound[1][LEFT], bound[1][BOTTOM]


def _cell_set_speeds(bound, v3, v1, width, height):
    grad = bound[1]
    grad[:, :] = 0.0
    grad[0, 0] = -(2.0 * v3 / width)
    grad[1, 1] = -(2.0 * v1 / height)


def _wall_set_speeds(bound, v3, v1, width, height):
    vel = bound[1]
    vel[LEFT] = v3
    vel[RIGHT] = -v3
    vel[BOTTOM] = v1
    vel[TOP] = -v1


def _cell_set_isotropic(bound, rate, width, height):
    grad = bound[1]
    grad[:, :] = 0.0
    grad[0, 0] = -rate
    grad[1, 1] = -rate


def _wall_set_isotropic(bound, rate, width, height):
    # cell.servo.inward_speed of each side, 0.5 rate l, on both of its walls
    vel = bound[1]
    vel[LEFT] = 0.5 * rate * width
    vel[RIGHT] = -(0.5 * rate * width)
    vel[BOTTOM] = 0.5 * rate * height
    vel[TOP] = -(0.5 * rate * height)


# each role's overload (the stub's arguments): the implementation of the boundary's kind, inlined
@overload(reading, inline="always")
def _reading(bound, discs, contacts, law, ctl_f, dt):
    return _cell_reading if is_periodic(bound) else _wall_reading


@overload(rest_gap, inline="always")
def _rest_gap(bound, discs, contacts, law, ctl_f, dt, n_bins, s1):
    return _cell_rest_gap if is_periodic(bound) else _wall_rest_gap


@overload(sides, inline="always")
def _sides(bound):
    return _cell_sides if is_periodic(bound) else _wall_sides


@overload(previous_speeds, inline="always")
def _previous_speeds(bound, width, height):
    return _cell_previous if is_periodic(bound) else _wall_previous


@overload(set_speeds, inline="always")
def _set_speeds(bound, v3, v1, width, height):
    return _cell_set_speeds if is_periodic(bound) else _wall_set_speeds


@overload(set_isotropic, inline="always")
def _set_isotropic(bound, rate, width, height):
    return _cell_set_isotropic if is_periodic(bound) else _wall_set_isotropic


@kernel(fastmath=False)
def stop_reason(bound, discs, contacts, law, ctl_f, ctl_i, state, dt, s1, s3):
    """The end reason's code (``REASONS``; 0: go on) of ``_servo_to_target``'s ``done()``: equilibrium
    (``equilibrium.at_equilibrium``) when ``ctl_f[HOLD] < 0``, else the hold of ``ctl_f[HOLD]`` s."""
    s1t, s3t, tol, unbalanced_tol, hold = ctl_f[0], ctl_f[1], ctl_f[2], ctl_f[3], ctl_f[4]
    at_target = abs(s1 - s1t) <= tol * s1t and abs(s3 - s3t) <= tol * s3t
    if hold < 0.0:
        if not at_target:
            return 0
        if unbalanced_ratio(discs[7], contacts[3], contacts[5][0]) > unbalanced_tol:
            return 0
        return 1 if rest_gap(bound, discs, contacts, law, ctl_f, dt, ctl_i[N_BINS], s1) <= tol * s1t else 0
    if math.isnan(state[REACHED]):
        if not at_target:
            return 0
        state[REACHED] = state[TIME]
    if state[TIME] - state[REACHED] < hold - 0.5 * dt:
        return 0
    return 2 if at_target else 3


@kernel(fastmath=False)
def rate_stop(ctl_f, ctl_i, state, counts, s1, s3):
    """The end reason's code of a constant-rate stage (``STRESS_REACHED`` or 0): the reading's mean
    stress joins the window (``state[WINDOW0:]``, a ring holding the last ``ctl_i[WINDOW]`` values) and the
    full window's mean, summed oldest first, is tested against the target ``ctl_f[0]`` (kPa)."""
    w = ctl_i[WINDOW]
    m = counts[FILLED] + 1
    state[WINDOW0 + (m - 1) % w] = 0.5 * (s1 + s3)
    counts[FILLED] = m
    if m < w:
        return 0
    total = 0.0
    for i in range(w):
        total += state[WINDOW0 + (m + i) % w]
    return STRESS_REACHED if total / w >= ctl_f[0] else 0


@kernel(fastmath=False, nogil=True)
def servo_loop(discs, bound, contacts, params, n_ranges, ctl_f, ctl_i, state, counts, info, read):
    """Servo intervals of a stress-controlled stage until one of the returns of the module docstring.

    ``discs, bound, contacts, params``: ``Simulation.kernel_args`` (the laws as plain tuples);
    ``ctl_f = (sigma1*, sigma3* (kPa), stress_tol, unbalanced_tol, hold (s; < 0: to equilibrium),
    thickness (m), modulus (Pa), dashpot per contact (N s/m), gain, integral gain, inertial number,
    density (kg/m^3, scaled), d_mean (m), servo interval time (s), pair reach (m, periodic), k'_N t (N/m,
    walls), strain rate (1/s, ``MODE_RATE``))``; ``ctl_i``, ``state``, ``counts`` as the module's index
    names; ``read`` gets the last reading ``(sigma1, sigma3)`` (kPa).
    """
    pair_values, wall_values, dt, alpha, skin = params
    law = PairLaw(*pair_values)
    laws = (law, WallLaw(*wall_values), dt, alpha, skin)
    damper = ctl_f[7]
    at_rate = ctl_i[MODE] == MODE_RATE
    while True:
        s1, s3, n_lateral, n_axial = reading(bound, discs, contacts, law, ctl_f, dt)
        read[0] = s1
        read[1] = s3
        if counts[STEP] > ctl_i[STEPS0]:
            if at_rate:
                reason = rate_stop(ctl_f, ctl_i, state, counts, s1, s3)
            else:
                reason = stop_reason(bound, discs, contacts, law, ctl_f, ctl_i, state, dt, s1, s3)
            if reason != 0:
                counts[REASON] = reason
                return OUT_STOP
        if counts[STEP] - ctl_i[STEPS0] >= ctl_i[MAX_STEPS]:
            return OUT_CAP
        width, height = sides(bound)
        if at_rate:
            set_isotropic(bound, ctl_f[RATE], width, height)
        else:
            prev3, prev1 = previous_speeds(bound, width, height)
            v3, v1 = inward_speeds(ctl_f, state, width, height, damper * py_max(1, n_lateral),
                                   damper * py_max(1, n_axial), prev3, prev1, s1, s3)
            set_speeds(bound, v3, v1, width, height)
        step_loop(discs, bound, contacts, laws, ctl_i[INTERVAL], counts[NEEDS_BUILD] != 0, info, n_ranges)
        if info[1] != STATUS_OK:
            return OUT_STATUS
        counts[STEP] += info[0]
        state[TIME] += info[0] * dt
        counts[REBUILDS] += info[3]
        counts[NEEDS_BUILD] = 0
        if counts[STEP] >= ctl_i[DUE]:
            return OUT_INTERVAL


class ServoLoop:
    """The Python face of :func:`servo_loop` for one stage on ``sim``: the loop's state between calls,
    and :meth:`run`, a step request of the cell's stage driver (``cell.batch``).

    ``ctl_f`` as :func:`servo_loop`'s; ``interval``, ``max_steps``, ``n_bins`` as ``Fidelity``'s
    ``servo_interval``, ``max_stage_steps``, ``n_angle_bins``; ``v_integral`` the servo's integral
    terms (lateral, axial; m/s) to start from. ``rate``: None for stress control, else the strain rate
    (1/s) of a constant-rate stage (``MODE_RATE``), which averages the last ``window`` readings. Set
    :attr:`due` (a step count) before each run.
    """

    def __init__(self, sim, ctl_f, interval: int, max_steps: int, n_bins: int, v_integral, rate: float | None = None,
                 window: int = 1):
        self.sim = sim
        if len(ctl_f) != RATE or int(window) < 1:
            raise ValueError(f"ServoLoop: {len(ctl_f)} controls, window {window!r}: need {RATE} controls and a "
                             "window of at least 1 reading")
        # one tuple length for both modes: one compiled loop
        self.ctl_f = tuple(float(v) for v in ctl_f) + (math.nan if rate is None else float(rate),)
        mode, w = (MODE_SERVO, 1) if rate is None else (MODE_RATE, int(window))
        self.ctl_i = np.array([interval, sim.step_count, max_steps, 0, n_bins, mode, w], dtype=np.int64)
        self.state = np.concatenate(([sim.time, v_integral[0], v_integral[1], math.nan], np.zeros(w)))
        self.counts = np.zeros(5, dtype=np.int64)
        self.info = np.zeros(4, dtype=np.int64)
        self.read = np.zeros(2)
        self.due = sim.step_count
        self.outcome = OUT_INTERVAL

    @property
    def reason(self) -> str:
        """The end reason (``OUT_STOP``), else ``""``."""
        return REASONS[int(self.counts[REASON])]

    @property
    def v_integral(self) -> list:
        return [float(self.state[V_INT_LATERAL]), float(self.state[V_INT_AXIAL])]

    def run(self) -> int:
        """Run servo intervals until the kernel returns; book its steps on the simulation; return the steps
        run. A DEM status is booked as ``Simulation.run`` does (``Simulation.account``: the contact table
        grows and the rest of the interval runs, or a ``SimulationError``)."""
        sim = self.sim
        steps = sim.step_count
        self.ctl_i[DUE] = self.due
        self.counts[:FILLED] = (sim.step_count, sim.rebuilds, sim.needs_build, 0)  # the window stays filled
        self.state[TIME] = sim.time
        kern = sim.kernel()
        if kern is serial_kernel:
            self.outcome = self._call(sim, 1)
        else:
            with parallel.threads(sim.threads):
                if sim.adapt_threads:
                    kern = sim.chooser.pick(sim, serial_kernel, kern)
                t0 = time.perf_counter()
                self.outcome = self._call(sim, 1 if kern is serial_kernel else numba.get_num_threads())
                sim.chooser.ran(time.perf_counter() - t0)
        sim.step_count = int(self.counts[STEP])
        sim.time = float(self.state[TIME])
        sim.rebuilds = int(self.counts[REBUILDS])
        sim.needs_build = bool(self.counts[NEEDS_BUILD])
        if self.outcome == OUT_STATUS:
            done = sim.account(*(int(v) for v in self.info))
            sim.run(int(self.ctl_i[INTERVAL]) - done)
            self.outcome = OUT_INTERVAL
        return sim.step_count - steps

    def _call(self, sim, n_ranges: int) -> int:
        discs, bound, contacts, params, _, _ = sim.kernel_args(int(self.ctl_i[INTERVAL]))
        return servo_loop(discs, bound, contacts, params, n_ranges, self.ctl_f, self.ctl_i, self.state, self.counts,
                          self.info, self.read)




def run_loops(loops, n_threads: int) -> list:
    """Run each :class:`ServoLoop` of ``loops`` (of distinct simulations on the serial kernel), on
    ``n_threads`` pooled OS threads when more than one (``core.batch``'s pool: threads that block, not
    spin, while they wait); return the ``SimulationError`` or None of each."""
    def one(loop):
        try:
            loop.run()
        except SimulationError as exc:
            return exc
        return None
    if n_threads <= 1 or len(loops) < 2:
        return [one(loop) for loop in loops]
    return list(_pool.get(n_threads).map(one, loops))
