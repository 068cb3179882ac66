"""``DIR/manifest.json`` of a programme run (docs/results.md, docs/programmes.md).

It holds the programme text (``dem-lab resume`` re-reads the programme from here, not from the
file, so a resumed run is the run that was started), the scale, the dem-lab / numpy / numba /
xarray versions, the specimen seed of every test and the status of every test:
``pending`` -> ``running`` -> ``done`` or ``failed`` (with the error message). Only the
process that schedules the tests writes it, atomically (temporary file, then ``os.replace``).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path

import numba
import numpy
import xarray

from dem_lab import __version__
from dem_lab.specimen import PROTOCOL

from .programme import Programme, parse_programme

STATUSES = ("pending", "running", "done", "failed")
FORMAT = "dem-lab programme run, version 1"


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def versions() -> dict:
    return {"dem_lab": __version__, "numpy": numpy.__version__, "numba": numba.__version__,
            "xarray": xarray.__version__, "python": sys.version.split()[0], "platform": platform.platform()}


class Manifest:
    """The manifest of one output directory."""

    def __init__(self, directory, data: dict):
        self.directory = Path(directory)
        self.data = data

    @property
    def path(self) -> Path:
        return self.directory / "manifest.json"

    @property
    def tests(self) -> dict:
        return self.data["tests"]

    @classmethod
    def create(cls, directory, prog: Programme) -> Manifest:
        data = {
            "format": FORMAT, "created": now(), "updated": now(),
            "programme": {"name": prog.name, "file": str(Path(prog.file).resolve()), "text": prog.text,
                          "sha256": hashlib.sha256(prog.text.encode()).hexdigest()},
            "scale": prog.scale, "versions": versions(),
            "specimen": {**prog.specimen, "protocol": PROTOCOL},
            "material": asdict(prog.material), "fidelity": asdict(prog.fidelity),
            "suction_model": {"a": prog.suction_model.a, "b_per_kPa": prog.suction_model.b,
                              "track_void_ratio": prog.track_void_ratio},
            "seeds": {t.test_id: t.seed for t in prog.tests},
            "tests": {t.test_id: {"status": "pending", "stages": len(t.stages), "stages_done": 0,
                                  "figures": t.attrs["figures"], "seed": t.seed, "sweep": t.sweep,
                                  "file": f"{t.test_id}.nc"} for t in prog.tests},
            "runs": [],
        }
        m = cls(directory, data)
        m.save()
        return m

    @classmethod
    def load(cls, directory) -> Manifest:
        path = Path(directory) / "manifest.json"
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") != FORMAT:
            raise ValueError(f"{path}: not a dem-lab programme run manifest (format {data.get('format')!r})")
        return cls(directory, data)

    def programme(self) -> Programme:
        """The programme as it was started (text from the manifest, at the manifest's scale)."""
        p = self.data["programme"]
        return parse_programme(p["text"], p["file"], self.data["scale"])

    def start_run(self, command: str, workers: int, dask: str | None) -> None:
        self.data["runs"].append({"command": command, "started": now(), "workers": workers, "dask": dask,
                                  "versions": versions()})
        self.save()

    def set(self, test_id: str, status: str, **info) -> None:
        if status not in STATUSES:
            raise ValueError(f"status {status!r}: must be one of {STATUSES}")
        entry = self.tests[test_id]
        entry["status"] = status
        for stale in ("error", "traceback", "note"):
            entry.pop(stale, None)
        entry.update(info)
        self.save()

    def save(self) -> None:
        self.data["updated"] = now()
        self.directory.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f"manifest.json.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(self.data, indent=1), encoding="utf-8")
        os.replace(tmp, self.path)
