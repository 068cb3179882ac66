"""The boundary object (``dem_lab.boundary``): both boundaries implement the whole interface, own the state
arrays the core saves, and the layers above ask them instead of testing a boundary's name."""

from __future__ import annotations

import copy
import inspect
import pathlib
import pickle
import re
import subprocess
import sys

import numpy as np
import pytest

from dem_lab import Specimen
from dem_lab import boundary as boundaries
from dem_lab.boundary import PERIODIC, WALLS, Boundary
from dem_lab.bounds import InputError
from dem_lab.core import PeriodicSimulation, Simulation
from dem_lab.core.simulation import STATE_SCALARS

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: a comparison of a value with a boundary's name, as the layers used to branch
NAME_TEST = re.compile(r"""(==|!=)\s*["'](walls|periodic)["']|["'](walls|periodic)["']\s*(==|!=)""")
#: where a name may still be compared: the argument parsing of programme files (the specimen table keeps
#: the key only for a periodic specimen, so walled programmes keep the dict they had)
ALLOWED = {"paths/programme.py"}


def _abstract(cls) -> set[str]:
    """The methods of ``cls`` whose body only raises ``NotImplementedError``."""
    out = set()
    for name, f in vars(cls).items():
        if inspect.isfunction(f) and inspect.getsource(f).rstrip().endswith("raise NotImplementedError"):
            out.add(name)
    return out


def test_the_interface_has_methods_to_implement():
    assert {"simulation_class", "measurements", "servo", "check_state", "initial_attrs"} <= _abstract(Boundary)


@pytest.mark.parametrize("kind", [WALLS, PERIODIC], ids=lambda b: b.name)
def test_each_boundary_implements_the_whole_interface(kind):
    missing = sorted(name for name in _abstract(Boundary) if getattr(type(kind), name) is getattr(Boundary, name))
    assert missing == []
    assert kind.name and kind.label and kind.protocol and kind.shape_attr and kind.state_dims


@pytest.mark.parametrize("name", ["WallMeasurements", "PeriodicMeasurements"])
def test_each_boundary_measures_everything_the_cell_reads(name):
    """Both measurement classes implement every method the shared ``CellMeasurements`` leaves to them."""
    from dem_lab.cell import measurements

    cls = getattr(measurements, name)
    todo = _abstract(measurements.CellMeasurements)
    assert {"stresses", "servo_stresses", "strains", "strain_rates", "area"} <= todo
    assert sorted(m for m in todo if getattr(cls, m) is getattr(measurements.CellMeasurements, m)) == []


def test_the_boundaries_by_name_and_from_files():
    assert boundaries.NAMES == ("walls", "periodic")
    assert boundaries.named("boundary", "periodic") is PERIODIC and boundaries.named("b", WALLS) is WALLS
    with pytest.raises(InputError, match=r"shape = 'round': must be one of 'walls', 'periodic'"):
        boundaries.named("shape", "round")
    assert boundaries.of_file({}) is WALLS   # files from before periodic cells
    assert boundaries.of_file({"boundary": "periodic"}) is PERIODIC
    with pytest.raises(ValueError, match="attribute boundary = 'round'"):
        boundaries.of_file({"boundary": "round"})


@pytest.mark.parametrize("kind,sim_class", [(WALLS, Simulation), (PERIODIC, PeriodicSimulation)],
                         ids=["walls", "periodic"])
def test_the_saved_state_arrays_are_those_the_simulation_saves(kind, sim_class):
    """The boundary's ``state_dims`` name every array of ``state_dict`` but the radius (the results hold it),
    each with as many dims as the array has, of the sizes the dims say."""
    rng = np.random.default_rng(1)
    n, side = 30, 0.1
    pos = rng.uniform(0.01, side - 0.01, (n, 2))
    radius = np.full(n, 1e-3)
    assert kind.simulation_class() is sim_class
    sim = sim_class(pos, radius, kind.new_shape(side, side), dt=1e-9)
    state = sim.state_dict()
    arrays = set(state) - set(STATE_SCALARS) - {"radius"}
    assert set(kind.state_dims) == arrays
    sizes = {"particle": n, "xy": 2, "edge": 2, "wall": 4, "pair": None}
    for name, dims in kind.state_dims.items():
        shape = np.shape(state[name])
        assert len(shape) == len(dims), name
        assert all(sizes[d] in (None, s) for d, s in zip(dims, shape, strict=True)), (name, dims, shape)


def test_a_pickled_or_copied_specimen_keeps_the_one_boundary_object():
    """Specimens cross process pools pickled: the boundary comes back as the same object, not a copy."""
    h = np.diag([0.1, 0.1])
    spec = Specimen(np.array([[0.05, 0.05]]), np.array([0.01]), None, cell=h)
    assert pickle.loads(pickle.dumps(spec)).bounded_by is PERIODIC
    assert copy.deepcopy(WALLS) is WALLS


def test_the_shapes_and_their_boxes():
    assert np.array_equal(WALLS.new_shape(0.2, 0.4), [0.0, 0.2, 0.0, 0.4])
    h = PERIODIC.new_shape(0.2, 0.4)
    assert np.array_equal(h, np.diag([0.2, 0.4])) and np.array_equal(PERIODIC.box(h), [0.0, 0.2, 0.0, 0.4])
    assert WALLS.area(WALLS.new_shape(0.2, 0.4)) == pytest.approx(0.08)
    assert PERIODIC.area(np.array([[0.2, 0.1], [0.0, 0.4]])) == pytest.approx(0.08)


def test_a_periodic_picture_leaves_out_the_contacts_across_the_edges_and_walls_keep_all():
    x, y = np.array([0.01, 0.09, 0.05]), np.array([0.05, 0.05, 0.06])
    ci, cj = np.array([0, 0]), np.array([1, 2])   # 0-1 across the x edge of a 0.1 m cell, 0-2 inside
    box = (0.0, 0.1, 0.0, 0.1)
    assert PERIODIC.drawn_pairs(x, y, ci, cj, box).tolist() == [False, True]
    assert WALLS.drawn_pairs(x, y, ci, cj, box).tolist() == [True, True]


def test_the_report_and_the_env_draw_the_specimen_with_one_function():
    pytest.importorskip("matplotlib")
    from dem_lab.envs import render
    from dem_lab.reports import figures

    from dem_lab import picture

    assert figures.draw is picture.draw_specimen and render.draw is picture.draw_specimen


def test_no_layer_above_the_core_tests_a_boundary_name():
    """Outside the boundary package (and the core, which picks the kernel by the boundary tuple's type), no
    module compares a value with ``"walls"`` or ``"periodic"`` but the argument parsing in :data:`ALLOWED`."""
    found = set()
    for top in ("dem_lab", "envs", "paths", "reports"):
        for path in (ROOT / top).rglob("*.py"):
            rel = path.relative_to(ROOT).as_posix()
            if rel.startswith(("dem_lab/boundary/", "dem_lab/core/")):
                continue
            if any(NAME_TEST.search(line) for line in path.read_text().splitlines()):
                found.add(rel)
    assert found == ALLOWED


def test_the_boundary_package_imports_first_in_a_fresh_process():
    r = subprocess.run([sys.executable, "-c", "import dem_lab.boundary, dem_lab.picture"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
