"""What ``import dem_lab`` loads: no Gymnasium, no matplotlib; the lab's names on first use; no import loop
between the command line and its subcommands."""

from __future__ import annotations

import subprocess
import sys


def _python(code: str) -> str:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_import_dem_lab_loads_neither_gymnasium_nor_matplotlib():
    assert _python("import dem_lab, sys; print('gymnasium' in sys.modules, 'matplotlib' in sys.modules)") \
        == "False False"


def test_the_lab_names_load_their_layer_on_first_use():
    out = _python("import sys, dem_lab; from dem_lab import Specimen, TriaxialCell; "
                  "from dem_lab.cell import TriaxialCell as cell; from dem_lab.specimen import Specimen as spec; "
                  "print(TriaxialCell is cell, Specimen is spec, 'gymnasium' in sys.modules, "
                  "[n for n in dem_lab.__all__ if not hasattr(dem_lab, n)])")
    assert out == "True True False []"


def test_import_dem_lab_envs_registers_the_env_id():
    assert _python("import dem_lab.envs, gymnasium; print('dem_lab/WettingPath-v0' in gymnasium.registry)") == "True"


def test_the_run_subcommand_does_not_import_the_command_line_back():
    """``dem_lab.cli`` imports its subcommands (``import_module``); a subcommand imports none of it."""
    assert _python("import sys, dem_lab.paths.cli_run; print('dem_lab.cli' in sys.modules)") == "False"


def test_every_top_level_module_imports_first_in_a_fresh_process():
    """No import loop, whichever module a program imports first: now that ``import dem_lab`` loads no layer,
    a module imported first (``dem_lab.validation`` by the report, say) must not meet a package of the lab
    half-initialised. Every module at the top of ``dem_lab`` and the entry modules of the layers above."""
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1]
    names = sorted(f"dem_lab.{p.stem}" for p in (root / "dem_lab").glob("*.py")
                   if p.stem not in ("__init__", "__main__"))
    names += ["dem_lab.cell", "dem_lab.core", "dem_lab.reports.load", "dem_lab.reports.report", "dem_lab.paths.runner"]
    code = ("import subprocess, sys\n"
            f"names = {names!r}\n"
            "bad = [n for n in names if subprocess.run([sys.executable, '-c', f'import {n}'],"
            " capture_output=True).returncode]\n"
            "print(bad)")
    assert _python(code) == "[]"


def test_every_source_folder_is_a_package_of_the_wheel():
    """A plain ``pip install .`` (the README's main job) ships only the packages pyproject.toml lists; the
    editable install of the tests finds every folder anyway, so a new sub-package left out of the list
    passes every other test and breaks the installed ``dem-lab``."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    tool = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {v: k for k, v in tool["package-dir"].items()}   # folder -> package name
    listed = set(tool["packages"])
    for top, name in folders.items():
        for d in sorted((root / top).rglob("*")):
            if d.is_dir() and "__pycache__" not in d.parts and (any(d.glob("*.py")) or any(d.glob("*.toml"))):
                package = ".".join([name, *d.relative_to(root / top).parts])
                assert package in listed, f"{d.relative_to(root)} is not in pyproject.toml's packages"
