"""Where a result came from: the dem-lab version, the git commit of the checkout it ran from, and the
CF-1.10 global attributes every result file carries (docs/results.md, "Attributes")."""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

from . import __version__

CONVENTIONS = "CF-1.10"
REFERENCES = ("Simulating the collapse of unsaturated soil by DEM (2002): the model's seed paper; "
              "dem-lab docs/physics.md for the equations and the choices it leaves open")


@functools.cache
def git_commit() -> str | None:
    """The commit of the git checkout dem-lab is imported from, with ``-dirty`` when it has
    uncommitted changes; None for an installed copy outside git or without a git program."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "describe", "--always", "--dirty", "--abbrev=12",
                              "--match", "no-tags-just-the-commit"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and commit else None


def source() -> str:
    """``dem-lab 0.1.0 (git 0123456789ab)``, or without the commit when it is not known."""
    commit = git_commit()
    return f"dem-lab {__version__}" + (f" (git {commit})" if commit else "")


def cf_attrs() -> dict:
    """The CF global attributes that do not depend on the run (``title`` and ``history`` do)."""
    attrs = {"Conventions": CONVENTIONS, "source": source(), "references": REFERENCES}
    if git_commit():
        attrs["dem_lab_git_commit"] = git_commit()
    return attrs
