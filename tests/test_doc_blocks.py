"""The Python examples of README.md and docs/*.md run as tests: a renamed argument fails here, not for a user.

Every fenced ```python block runs, in a fresh namespace, in a temporary working directory, with these
documented changes that keep it small (the API calls and their arguments stay as written):

* :data:`SUBSTITUTIONS`, applied to the block's text: large specimens and long paths shrink
  (walled specimens to 80 discs, the smallest that generates; periodic cells and env specimens to 40;
  shear to 1 % axial strain; compression to 200 kPa where the docs go to 2000; PPO to one 16-step rollout);
* ``TriaxialCell`` defaults to ``Fidelity.quick()`` instead of ``Fidelity.paper()`` (a block that passes a
  fidelity keeps it);
* names a block uses without defining it: ``spec`` (a specimen of the block before it in the docs), and
  ``runs/quick`` in the working directory is a tiny programme run (``conftest.tiny_study_run``, whose
  tests include ``iso_Ps5``).

A block that is deliberately not runnable carries ``<!-- not run: REASON -->`` on the line before its
fence; ``test_every_exclusion_has_a_reason`` holds each to a reason. Such a block is left out of the
parametrisation (CI refuses skipped tests).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from conftest import ROOT

import dem_lab
import dem_lab.cell
from dem_lab.cell import Fidelity
from dem_lab.specimen import Specimen

#: (pattern, replacement, why), applied in order to every block's text
SUBSTITUTIONS = (
    (r'Specimen\.paper\(n=\d+(, seed=\d+, boundary="periodic")', r"Specimen.paper(n=40\1",
     "periodic cell of 40 discs"),
    (r"Specimen\.paper\(n=\d+(, seed=\d+\))", r"Specimen.paper(n=80\1", "walled specimen of 80 discs"),
    (r"axial_strain=0\.\d+", "axial_strain=0.01", "shear to 1 % axial strain"),
    (r"compress\(p=2000\)", "compress(p=200)", "compression to 200 kPa"),
    (r'(gym\.make(?:_vec)?\("dem_lab/WettingPath-v0")', r"\1, n=40", "env specimens of 40 discs"),
    (r"num_envs=8", "num_envs=2", "two envs in a vector env"),
    (r'PPO\("MlpPolicy", venv\)\.learn\(20_000\)', 'PPO("MlpPolicy", venv, n_steps=8, batch_size=16).learn(16)',
     "one PPO rollout of 8 steps on 2 envs"),
)
MARKER = re.compile(r"<!--\s*not run:\s*(.*?)\s*-->")
FENCE = re.compile(r"^```python\s*$\n(.*?)^```\s*$", re.M | re.S)


def doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def blocks() -> list[tuple[str, str, str | None]]:
    """``(file:line, code, exclusion reason or None)`` of every python block of the docs."""
    out = []
    for f in doc_files():
        text = f.read_text()
        for m in FENCE.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            before = text[:m.start()].rstrip("\n").rsplit("\n", 1)[-1]
            marker = MARKER.search(before)
            out.append((f"{f.relative_to(ROOT)}:{line}", m.group(1), marker.group(1) if marker else None))
    return out


def small(code: str) -> str:
    for pattern, replacement, _ in SUBSTITUTIONS:
        code = re.sub(pattern, replacement, code)
    return code


RUN = [(where, code) for where, code, reason in blocks() if reason is None]


def test_the_docs_have_python_blocks_and_the_readme_example_runs():
    assert any(where.startswith("README.md:") for where, _ in RUN), "the README's API example is not run"
    assert len(RUN) >= 4


def test_every_exclusion_has_a_reason():
    for where, _, reason in blocks():
        assert reason is None or len(reason.split()) >= 3, f"{where}: `not run` needs a reason"


def test_every_substitution_is_used():
    """A substitution that matches no block any more is stale (its docs example changed)."""
    codes = [code for _, code in RUN]
    for pattern, _, why in SUBSTITUTIONS:
        assert any(re.search(pattern, c) for c in codes), f"substitution for {why!r} ({pattern}) matches no block"


class QuickCell(dem_lab.TriaxialCell):
    """``TriaxialCell`` with ``Fidelity.quick()`` as its default fidelity."""

    def __init__(self, specimen, material=None, fidelity=None, *args, **kw):
        super().__init__(specimen, material, fidelity or Fidelity.quick(), *args, **kw)


@pytest.mark.parametrize("where, code", RUN, ids=[w for w, _ in RUN])
def test_doc_block_runs(where, code, tiny_study_run, tmp_path, monkeypatch):
    if "stable_baselines3" in code:
        pytest.importorskip("stable_baselines3")
    monkeypatch.setenv("DEM_LAB_SPECIMENS", str(tmp_path / "specimens"))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "quick").symlink_to(tiny_study_run, target_is_directory=True)
    monkeypatch.setattr(dem_lab, "TriaxialCell", QuickCell)
    monkeypatch.setattr(dem_lab.cell, "TriaxialCell", QuickCell)
    namespace = {"__name__": "__doc_block__", "spec": Specimen.paper(n=80, seed=0)}
    exec(compile(small(code), where, "exec"), namespace)
