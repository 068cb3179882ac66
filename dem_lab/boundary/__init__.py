"""What bounds the discs, as one object: four walls (:data:`WALLS`) or a periodic cell (:data:`PERIODIC`).

Both implement :class:`~dem_lab.boundary.base.Boundary` (its docstring lists what a boundary answers).
The layers above the core ask the boundary object and never test its name: :func:`named` turns the
``boundary`` argument into the object, :func:`of_file` a file's ``boundary`` attr. A third boundary is
a third implementation here (docs/architecture.md, "Where to change what").
"""

from __future__ import annotations

from .. import bounds
from .base import DISC_DIMS, Boundary
from .periodic_cell import PeriodicCell
from .walled import Walls

WALLS = Walls(DISC_DIMS)
PERIODIC = PeriodicCell(DISC_DIMS)
#: every boundary by its name, the walls first (the default of specimens and files)
BY_NAME = {b.name: b for b in (WALLS, PERIODIC)}
#: the names the ``boundary`` argument takes
NAMES = tuple(BY_NAME)

__all__ = ["BY_NAME", "NAMES", "PERIODIC", "WALLS", "Boundary", "named", "of_file"]


def named(what: str, name) -> Boundary:
    """The boundary called ``name`` (one of :data:`NAMES`), else :class:`~dem_lab.bounds.InputError`
    naming the argument ``what``."""
    if isinstance(name, Boundary):
        return name
    try:
        return BY_NAME[name]
    except (KeyError, TypeError):
        raise bounds.InputError(f"{what} = {name!r}: must be one of {', '.join(map(repr, NAMES))}") from None


def of_file(attrs) -> Boundary:
    """The boundary of a file with global ``attrs``: its ``boundary`` attr; none means walls (files from
    before periodic cells). An unknown value is a ``ValueError`` naming it."""
    name = attrs.get("boundary", WALLS.name)
    if name not in BY_NAME:
        raise ValueError(f"attribute boundary = {name!r}: must be 'walls' or 'periodic'")
    return BY_NAME[name]
