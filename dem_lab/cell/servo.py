"""Servo walls: stress control per axis, strain-rate control of the axial wall.

Axis convention: axial = vertical (y, walls bottom/top, ``sigma_1``), lateral = horizontal (x,
walls left/right, ``sigma_3``). The two walls of an axis move symmetrically so the specimen's
centre stays put.

Stress servo law (after Yade's ``TriaxialStressController``): every ``servo_interval`` steps
each wall of a stress-controlled axis gets the inward speed

    v = gain * dF / (K_w * servo_interval * dt),     dF = (sigma* - sigma) L t,

where ``L`` is the wall's current length, ``t`` the thickness and ``K_w = k'_N * max(1, n_w)``
the summed normal stiffness of the wall's ``n_w`` contacts. As the assembly behind the wall is
softer than the wall contacts alone, this under-corrects and is stable for ``gain <= 1``. The
speed is capped so the axis never strains faster than the inertial-number limit

    eps_dot_max = I_max sqrt(p_ref / rho) / d_mean     (GDR MiDi 2004),

with ``p_ref = max(p, p_target, 1 kPa)``; strain-rate control moves the axial walls at exactly
``eps_dot`` (compression positive).
"""

from __future__ import annotations

import math

import numpy as np

from ..core.walls import BOTTOM, LEFT, RIGHT, TOP

P_REF_FLOOR = 1e3  # Pa: the rate cap never assumes less than 1 kPa of confinement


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


def servo_speed(sigma_target, sigma, wall_length, thickness, kn_wall, n_contacts, gain,
                interval_time, v_max):
    """Inward speed (m/s) of one wall under the stress servo law of the module docstring."""
    d_force = (sigma_target - sigma) * wall_length * thickness
    stiffness = kn_wall * max(1.0, float(n_contacts))
    v = gain * d_force / (stiffness * interval_time)
    return float(np.clip(v, -v_max, v_max))


def set_axis_speed(wall_vel, axis, inward_speed):
    """Move both walls of ``axis`` (0 lateral, 1 axial) inward at ``inward_speed`` (m/s)."""
    lo, hi = (LEFT, RIGHT) if axis == 0 else (BOTTOM, TOP)
    wall_vel[lo] = inward_speed
    wall_vel[hi] = -inward_speed
