"""Bad input is refused with a ``ValueError`` naming the bad value and the allowed range, before any step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem_lab.core import Material, Simulation, critical_time_step

WALLS = [0.0, 0.1, 0.0, 0.1]
POS = [[0.03, 0.05], [0.07, 0.05]]
RAD = [2.5e-3, 4.5e-3]


@pytest.mark.parametrize("pos, radius, walls, match", [
    (POS, [2.5e-3, 0.0], WALLS, r"radius\[1\] = 0.0 m.*finite and > 0"),
    (POS, [-1e-3, 4.5e-3], WALLS, r"radius\[0\] = -0.001 m.*finite and > 0"),
    (POS, [2.5e-3, math.nan], WALLS, r"radius\[1\] = nan m.*finite and > 0"),
    (np.zeros((0, 2)), [], WALLS, r"no particles.*N >= 1"),
    ([[0.03, 0.05], [math.nan, 0.05]], RAD, WALLS, r"pos\[1\] = \[nan, 0.05\] m.*finite"),
    ([[0.03, 0.05], [0.07, math.inf]], RAD, WALLS, r"pos\[1\].*inf.*finite"),
    ([[0.03, 0.05]], RAD, WALLS, r"pos has shape \(1, 2\), need \(2, 2\)"),
    (POS, RAD, [0.1, 0.0, 0.0, 0.1], r"walls cross: x_left = 0.1 m >= x_right = 0.0 m"),
    (POS, RAD, [0.0, 0.1, 0.2, 0.1], r"walls cross: y_bottom = 0.2 m >= y_top = 0.1 m"),
    (POS, RAD, [0.0, math.nan, 0.0, 0.1], r"wall_pos = .*nan.*4 finite values"),
    ([[0.03, 0.05], [0.2, 0.05]], RAD, WALLS, r"disc 1 at \[0.2, 0.05\] m lies outside the walls"),
    ([[0.07, 0.05], [0.03, 0.05], [0.07, 0.05]], RAD + [2.5e-3], WALLS,
     r"pos\[0\] = pos\[2\] = \[0.07, 0.05\] m: discs must not have the same centre"),
])
def test_simulation_refuses_bad_state(pos, radius, walls, match):
    with pytest.raises(ValueError, match=match):
        Simulation(pos, radius, walls)


@pytest.mark.parametrize("kw, match", [
    ({"dt": 0.0}, r"dt = 0.0 s.*need 0 < dt <= "),
    ({"dt": -1e-7}, r"dt = -1e-07 s.*need 0 < dt <= "),
    ({"dt": math.nan}, r"dt = nan s.*need 0 < dt <= "),
    ({"p_s": -1.0}, r"P_s = -1.0 N.*finite and >= 0"),
    ({"p_s": math.inf}, r"P_s = inf N.*finite and >= 0"),
    ({"local_damping": 1.0}, r"local_damping = 1.0.*\[0, 1\)"),
    ({"mass_scale": 0.0}, r"mass_scale = 0.0.*> 0"),
    ({"skin": -1e-4}, r"skin = -0.0001 m.*> 0"),
    ({"vel": [[0.0, 0.0]]}, r"vel shape \(1, 2\).*\(2, 2\)"),
])
def test_simulation_refuses_bad_parameters(kw, match):
    with pytest.raises(ValueError, match=match):
        Simulation(POS, RAD, WALLS, **kw)


def test_dt_above_critical_refused_naming_the_limit():
    """``dt`` just above ``critical_time_step`` is refused at construction and by the setter, and the
    message states the limit; a refused setter leaves the simulation untouched (no step run)."""
    dt_c = critical_time_step(np.array(RAD), Material())
    with pytest.raises(ValueError, match=rf"dt = {1.01 * dt_c!r} s.*need 0 < dt <= {dt_c:.4g} s"):
        Simulation(POS, RAD, WALLS, dt=1.01 * dt_c)
    sim = Simulation(POS, RAD, WALLS, dt=dt_c)
    before = sim.pos.copy()
    with pytest.raises(ValueError, match=r"critical time step"):
        sim.dt = 1.01 * dt_c
    assert sim.dt == dt_c and sim.step_count == 0
    np.testing.assert_array_equal(sim.pos, before)


def test_critical_step_scales_with_mass_scale_and_not_thickness():
    """Stiffness, dashpot and mass all scale with thickness, so the limit does not depend on it;
    a heavier density (mass_scale) raises it."""
    r = np.array(RAD)
    base = critical_time_step(r, Material())
    assert critical_time_step(r, Material(thickness=0.05)) == pytest.approx(base, rel=1e-12)
    assert critical_time_step(r, Material(), mass_scale=4.0) > base


@pytest.mark.parametrize("field, value, match", [
    ("kn_pp", 0.0, r"kn_pp = 0.0 N/m/m: must be a number in \(0, inf\) N/m/m"),
    ("etan_pp", -1.0, r"etan_pp = -1.0 N s/m/m: must be a number in \[0, inf\) N s/m/m"),
    ("phi_pp_deg", 90.0, r"phi_pp_deg = 90.0 deg: must be a number in \[0, 90\) deg"),
    ("thickness", math.nan, r"thickness = nan m: must be a number in \(0, inf\) m \(not nan\)"),
    ("density", True, r"density = True: a boolean is not a number"),
])
def test_material_refuses_bad_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        Material(**{field: value})


@pytest.mark.parametrize("kw", [{"vel": [[0.0, math.nan], [0.0, 0.0]]}, {"omega": [math.inf, 0.0]}])
def test_nonfinite_initial_velocity_refused(kw):
    """A NaN/inf initial velocity or spin is refused up front rather than failing after the first step."""
    with pytest.raises(ValueError, match=r"(vel|omega).*finite"):
        Simulation(POS, RAD, WALLS, **kw)


def test_threads_bench_refuses_a_turn_longer_than_a_round():
    """Before preparing any scene: a turn of more steps than a round would time nothing."""
    from dem_lab.bench.batch import bench_threads

    with pytest.raises(ValueError, match=r"--turn 3000: a turn cannot be longer than a round \(--steps 2000\)"):
        bench_threads(steps=2000, turn=3000)
