"""Servo walls: stress control per axis, strain-rate control of the axial wall.

Axis convention: axial = vertical (y, walls bottom/top, ``sigma_1``), lateral = horizontal (x,
walls left/right, ``sigma_3``). The two walls of an axis move symmetrically so the specimen's
centre stays put.

Stress servo law (a proportional controller, after Yade's ``TriaxialStressController`` but with
the specimen's stiffness instead of the wall contacts'): every ``servo_interval`` steps each wall
of a stress-controlled axis gets the inward speed

    u = dF / (K * servo_interval * dt + C),     dF = (sigma* - sigma) L_w t,
    v = gain * u + v_I,     v_I <- v_I + integral_gain * u    (PI control, anti-windup at the cap;
                                                             v_I halves when u changes sign)
    v_wall <- 0.5 v + 0.5 v_wall                              (smoothing, as Yade's stressDamping)
    K = 2 E L_w t / L_a,     C = eta'_N t max(1, n_w),

``K`` the force change per unit inward displacement of one wall of a specimen of modulus ``E``,
wall length ``L_w``, length ``L_a`` along the axis and thickness ``t``; ``C`` the dashpot of the
wall's ``n_w`` contacts, whose force ``C v`` answers a wall speed at once (without it the loop
gain through the dashpots exceeds 1 and the wall oscillates). ``E`` is taken as the
Table I normal stiffness ``k_N`` (N/m/m = Pa), an upper bound of the assembly's modulus, so the
law under-corrects (the wall contacts alone, as in Yade, are ~100x stiffer than the specimen
and make the servo that much slower). The speed is capped so the
axis never strains faster than the inertial-number limit

    eps_dot_max = I_max sqrt(p_ref / rho) / d_mean     (GDR MiDi 2004),

with ``p_ref = max(1 kPa, min(p, p_target))``: the confinement the specimen carries now, never
more than the target (so a transient force spike cannot raise the cap); strain-rate control moves
the axial walls at exactly
``eps_dot`` (compression positive).
"""

from __future__ import annotations

import collections
import math

from ..core.servo_loop import P_REF_FLOOR, SMOOTHING, ServoLoop, servo_speed  # the law: one home for both loops
from ..core.walls import BOTTOM, LEFT, RIGHT, TOP


class RunningMean:
    """The mean of the last ``size`` values given to :meth:`add`, ``-inf`` until ``size`` have come
    (a threshold on it is crossed by a sustained reading, not by one collision spike)."""

    def __init__(self, size: int):
        self.values = collections.deque(maxlen=int(size))

    def add(self, value: float) -> float:
        """Add ``value``; return the mean of the full window, else ``-inf``."""
        self.values.append(float(value))
        return sum(self.values) / len(self.values) if len(self.values) == self.values.maxlen else -math.inf


def wall_stresses(wall_load, wall_pos, thickness):
    """``(sigma1, sigma3)`` in Pa from the mean load of each pair of walls."""
    width = wall_pos[RIGHT] - wall_pos[LEFT]
    height = wall_pos[TOP] - wall_pos[BOTTOM]
    sigma1 = 0.5 * (wall_load[BOTTOM] + wall_load[TOP]) / (width * thickness)
    sigma3 = 0.5 * (wall_load[LEFT] + wall_load[RIGHT]) / (height * thickness)
    return sigma1, sigma3


def max_strain_rate(inertial_number, p_ref_pa, density, d_mean):
    """Largest strain rate (1/s) at inertial number ``I``: ``I sqrt(p / rho) / d``."""
    return inertial_number * math.sqrt(max(p_ref_pa, P_REF_FLOOR) / density) / d_mean


def slaved_width(hold, height_next: float) -> float:
    """The width (m) at which ``eps_v = eps1 + eps3`` keeps its value ``eps_v0`` when the height
    becomes ``height_next`` (m); ``hold = (eps_v0, width0, height0)``, the strains
    ``eps1 = (height0 - height) / height0``, ``eps3 = (width0 - width) / width0`` of
    ``CellMeasurements.strains``: ``width = width0 (1 - eps_v0 + eps1)`` (constant-volume shear)."""
    epsv0, width0, height0 = hold
    return width0 * (1.0 - epsv0 + (height0 - height_next) / height0)


def strain_rate(inward_speed, length):
    """The compressive strain rate (1/s) of a side of ``length`` (m) whose two ends move inward at
    ``inward_speed`` (m/s): ``2 v / l``."""
    return 2.0 * inward_speed / length


def inward_speed(rate, length):
    """The inverse of :func:`strain_rate`: the inward speed (m/s) of each end of a side of ``length`` (m)
    compressed at ``rate`` (1/s), ``rate l / 2``."""
    return 0.5 * rate * length


def set_axis_speed(wall_vel, axis, inward_speed):
    """Move both walls of ``axis`` (0 lateral, 1 axial) inward at ``inward_speed`` (m/s)."""
    lo, hi = (LEFT, RIGHT) if axis == 0 else (BOTTOM, TOP)
    wall_vel[lo] = inward_speed
    wall_vel[hi] = -inward_speed


class WallServo:
    """The servo of a cell's four walls (module docstring), one update per servo interval.

    A stress-controlled axis gets the PI speed of :func:`servo_speed` with the wall dashpots of
    its current contacts, capped by the inertial-number rate at the confinement the specimen
    carries (:func:`max_strain_rate`), and smoothed: ``SMOOTHING`` of the new command plus the
    rest of the old speed (Yade's ``stressDamping``: it removes the alternating mode that the
    wall dashpots feed back into the force). Under strain-rate control the axial walls move at
    the rate, and the lateral servo gets a feed-forward: an isochoric specimen would extend
    laterally at the axial rate, so the servo corrects only for dilatancy and the path; its cap
    is at least four times the axial rate, so the lateral walls can follow dilation.

    The servo owns its integral terms (lateral, axial); :meth:`reset` clears them at each stage.
    """

    def __init__(self, fidelity, material, d_mean: float):
        self.fidelity = fidelity
        self.material = material
        self.d_mean = d_mean
        self.reset()

    def reset(self) -> None:
        self.v_integral = [0.0, 0.0]  # m/s: lateral, axial

    def update(self, sim, sigma1: float, sigma3: float, sigma1_target: float, axial_rate, lateral) -> None:
        """Set ``sim.wall_vel`` from the reading ``(sigma1, sigma3)`` (kPa).

        ``sigma1_target`` (kPa) is the axial target when ``axial_rate`` is None (stress control),
        else the axial walls strain at ``axial_rate`` (1/s). ``lateral`` is ``("sigma3", value)``
        (hold ``sigma3``, kPa), ``("p", value)`` (hold ``p``: ``sigma3* = 2 p - sigma1``) or
        ``("epsv", hold)`` (the lateral strain slaved to the axial one, :meth:`slave_lateral`).
        """
        if lateral[0] == "epsv":
            return self.slave_lateral(sim, axial_rate, lateral[1])
        w = sim.wall_pos
        c_w = self.dashpot()
        nc = sim.wall_contacts
        v3, v1 = self.inward_speeds(
            sim, (w[RIGHT] - w[LEFT], w[TOP] - w[BOTTOM]),
            (c_w * max(1, min(nc[LEFT], nc[RIGHT])), c_w * max(1, min(nc[BOTTOM], nc[TOP]))),
            (sim.wall_vel[LEFT], sim.wall_vel[BOTTOM]), sigma1, sigma3, sigma1_target, axial_rate, lateral)
        set_axis_speed(sim.wall_vel, 0, v3)
        set_axis_speed(sim.wall_vel, 1, v1)

    def dashpot(self) -> float:
        """The dashpot ``C`` (N s/m) of one contact of the servo law (module docstring): a wall contact's
        ``eta'_N t``."""
        return self.material.etan_pw * self.material.thickness

    def compiles(self, sim) -> bool:
        """Whether the compiled servo loop (``core.servo_loop``) can run this boundary's stress control."""
        return True

    def loop_controls(self, sim, target: dict, hold: float | None) -> tuple:
        """``ctl_f`` of the compiled loop (``core.servo_loop.servo_loop``, less the strain rate): stress
        control of both axes at ``target`` (kPa) to equilibrium (``hold`` None) or for ``hold`` simulated
        seconds, with this servo's law and tolerances."""
        f, m = self.fidelity, self.material
        return (target["sigma1"], target["sigma3"], f.stress_tol, f.unbalanced_tol, -1.0 if hold is None else hold,
                m.thickness, m.kn_pp, self.dashpot(), f.servo_gain, f.servo_integral_gain, f.inertial_number,
                sim.mass_scale * m.density, self.d_mean, f.servo_interval * sim.dt,
                getattr(sim, "reach", 0.0),  # a periodic cell's pair reach (its measurements' frame)
                m.kn_pw * m.thickness)

    def compiled_loop(self, sim, target: dict, hold: float | None) -> ServoLoop:
        """The compiled loop (``core.servo_loop.ServoLoop``) of :meth:`loop_controls` from this servo's
        integral terms: what ``StageLoop._servo_to_target`` runs on the Python loop."""
        f = self.fidelity
        return ServoLoop(sim, self.loop_controls(sim, target, hold), f.servo_interval, f.max_stage_steps,
                         f.n_angle_bins, self.v_integral)

    def rate_loop(self, sim, p: float, rate: float, window: int) -> ServoLoop:
        """The compiled loop of a constant-rate isotropic compression to ``p`` (kPa): both axes at the strain
        rate ``rate`` (1/s, :meth:`strain_isotropic`) until the mean of the last ``window`` readings of the
        mean stress reaches ``p`` (``TriaxialCell.compress(inertial_number=...)``)."""
        f = self.fidelity
        return ServoLoop(sim, self.loop_controls(sim, {"sigma1": p, "sigma3": p}, None), f.servo_interval,
                         f.max_stage_steps, f.n_angle_bins, self.v_integral, rate=rate, window=window)

    def slave_lateral(self, sim, axial_rate: float, hold) -> None:
        """The axial walls strain at ``axial_rate`` (1/s); the lateral walls move so that at the end
        of the servo interval (walls move at constant speed, ``x += v dt``) the width is
        :func:`slaved_width` of the height then: ``eps_v`` stays at ``hold[0]``, with no drift."""
        w, span = sim.wall_pos, self.fidelity.servo_interval * sim.dt
        width, height = w[RIGHT] - w[LEFT], w[TOP] - w[BOTTOM]
        v1 = inward_speed(axial_rate, height)
        set_axis_speed(sim.wall_vel, 1, v1)
        set_axis_speed(sim.wall_vel, 0, 0.5 * (width - slaved_width(hold, height - 2.0 * v1 * span)) / span)

    def stop(self, sim) -> None:
        """Stop the walls (the end of a stage)."""
        sim.wall_vel[:] = 0.0

    def strain_isotropic(self, sim, rate: float) -> None:
        """Both axes compress at the strain rate ``rate`` (1/s): no stress feedback (constant-rate
        loading, ``TriaxialCell.compress(inertial_number=...)``)."""
        w = sim.wall_pos
        set_axis_speed(sim.wall_vel, 0, inward_speed(rate, w[RIGHT] - w[LEFT]))
        set_axis_speed(sim.wall_vel, 1, inward_speed(rate, w[TOP] - w[BOTTOM]))

    def inward_speeds(self, sim, sides, damping, previous, sigma1: float, sigma3: float, sigma1_target: float,
                      axial_rate, lateral):
        """The inward speeds ``(v3, v1)`` (m/s) of a lateral and an axial wall under the servo law (class
        docstring), for a specimen of ``sides = (width, height)`` (m) whose walls' contact dashpots are
        ``damping = (C_lateral, C_axial)`` (N s/m) and move at ``previous = (v3, v1)`` now; the reading and
        the targets as :meth:`update`. Boundary-neutral: ``periodic_servo`` turns the speeds into strain
        rates of a periodic cell (:func:`strain_rate`)."""
        f, m = self.fidelity, self.material
        interval_time = f.servo_interval * sim.dt
        rho = sim.mass_scale * m.density
        width, height = sides
        kind, value = lateral
        s3_target = max(2.0 * value - sigma1, 1e-3) if kind == "p" else value
        p_ref = 1e3 * min(0.5 * (sigma1 + sigma3), 0.5 * (sigma1_target + s3_target))
        rate_cap = max_strain_rate(f.inertial_number, p_ref, rho, self.d_mean)
        t = m.thickness
        lateral_cap = rate_cap if axial_rate is None else max(rate_cap, 4.0 * axial_rate)
        v3, self.v_integral[0] = servo_speed(
            s3_target * 1e3, sigma3 * 1e3, height, width, t, m.kn_pp, damping[0],
            f.servo_gain, interval_time, lateral_cap * width / 2, self.v_integral[0], f.servo_integral_gain)
        if axial_rate is not None:
            v3 -= axial_rate * width / 2
        v3 = SMOOTHING * v3 + (1.0 - SMOOTHING) * previous[0]
        if axial_rate is None:
            v1, self.v_integral[1] = servo_speed(
                sigma1_target * 1e3, sigma1 * 1e3, width, height, t, m.kn_pp, damping[1],
                f.servo_gain, interval_time, rate_cap * height / 2, self.v_integral[1], f.servo_integral_gain)
            v1 = SMOOTHING * v1 + (1.0 - SMOOTHING) * previous[1]
        else:
            v1 = axial_rate * height / 2
        return v3, v1
