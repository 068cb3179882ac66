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

import math

from ..core.walls import BOTTOM, LEFT, RIGHT, TOP

P_REF_FLOOR = 1e3  # Pa: the rate cap never assumes less than 1 kPa of confinement
SMOOTHING = 0.5  # weight of the new command in the applied wall speed (the rest: the old speed)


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


def servo_speed(sigma_target, sigma, wall_length, axis_length, thickness, modulus, wall_damping, gain,
                interval_time, v_max, v_integral=0.0, integral_gain=0.0):
    """Inward speed (m/s) of one wall under the stress servo law; returns ``(v, v_integral)``.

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
    v_integral = min(max(v_integral + integral_gain * u, -v_max), v_max)
    return min(max(gain * u + v_integral, -v_max), v_max), v_integral


def set_axis_speed(wall_vel, axis, inward_speed):
    """Move both walls of ``axis`` (0 lateral, 1 axial) inward at ``inward_speed`` (m/s)."""
    lo, hi = (LEFT, RIGHT) if axis == 0 else (BOTTOM, TOP)
    wall_vel[lo] = inward_speed
    wall_vel[hi] = -inward_speed
