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
import platform
import sys
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path

import numba
import numpy
import xarray

from dem_lab import __version__
from dem_lab.atomic import replacing
from dem_lab.boundary import WALLS, named
from dem_lab.bounds import InputError

from .programme import Programme, parse_programme
from .schema import SCALES, ProgrammeError

STATUSES = ("pending", "running", "done", "failed")
FORMAT = "dem-lab programme run, version 1"


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def versions() -> dict:
    return {"dem_lab": __version__, "numpy": numpy.__version__, "numba": numba.__version__,
            "xarray": xarray.__version__, "python": sys.version.split()[0], "platform": platform.platform()}


class ManifestError(InputError):
    """A ``manifest.json`` that cannot be read, is not a dem-lab manifest, or was edited."""


def _check_layout(path: Path, data: dict) -> None:
    """The keys ``dem-lab resume`` relies on, with their types; a problem names the key."""
    def need(ok: bool, key: str, what: str) -> None:
        if not ok:
            raise ManifestError(f"{path}: {key} must be {what}")
    prog = data.get("programme")
    need(isinstance(prog, dict), "programme", "an object with the programme's name, file, text and sha256")
    for key in ("file", "text", "sha256"):
        need(isinstance(prog.get(key), str), f"programme.{key}", "a string")
    need(data.get("scale") in SCALES, "scale", f"one of {', '.join(SCALES)}")
    need(isinstance(data.get("runs"), list), "runs", "a list")
    tests = data.get("tests")
    need(isinstance(tests, dict) and tests, "tests", "an object of test id -> status")
    for tid, entry in tests.items():
        need(isinstance(entry, dict) and entry.get("status") in STATUSES, f"tests.{tid}.status",
             f"one of {', '.join(STATUSES)}")
        need(isinstance(entry.get("file"), str) and Path(entry["file"]).name == entry["file"], f"tests.{tid}.file",
             "a file name in the directory")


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
            "specimen": {**prog.specimen,
                         "protocol": named("boundary", prog.specimen.get("boundary", WALLS.name)).protocol},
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
        """Read ``directory/manifest.json``; :class:`ManifestError` names the file and what is wrong."""
        path = Path(directory) / "manifest.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ManifestError(f"{path}: no such file (not a 'dem-lab run' output directory)") from None
        except UnicodeDecodeError as exc:
            raise ManifestError(f"{path}: not UTF-8 text ({exc.reason} at offset {exc.start})") from None
        except json.JSONDecodeError as exc:
            raise ManifestError(f"{path}: not valid JSON ({exc})") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            found = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise ManifestError(f"{path}: not a dem-lab programme run manifest (format {found!r})")
        _check_layout(path, data)
        return cls(directory, data)

    def programme(self) -> Programme:
        """The programme as it was started (text from the manifest, at the manifest's scale).

        Refused (:class:`ManifestError`) when the text no longer matches the SHA-256 recorded with it,
        or when its tests are not the manifest's: the manifest was edited by hand.
        """
        p = self.data["programme"]
        digest = hashlib.sha256(p["text"].encode()).hexdigest()
        if digest != p["sha256"]:
            raise ManifestError(f"{self.path}: programme.text does not match programme.sha256 (recorded "
                                f"{p['sha256']}, the text hashes to {digest}): the manifest was edited; refusing to "
                                "resume a programme other than the one that was started")
        try:
            prog = parse_programme(p["text"], p["file"], self.data["scale"])
        except ProgrammeError as exc:
            problems = "; ".join(exc.problems)
            raise ManifestError(f"{self.path}: programme.text (started from {p['file']}) is not a valid programme: "
                                f"{problems}: the manifest was edited; refusing to resume it") from None
        ids, listed = [t.test_id for t in prog.tests], list(self.tests)
        if sorted(ids) != sorted(listed):
            extra, gone = sorted(set(ids) - set(listed)), sorted(set(listed) - set(ids))
            raise ManifestError(f"{self.path}: the programme's tests are not the manifest's (only in the programme: "
                                f"{', '.join(extra) or 'none'}; only in the manifest: {', '.join(gone) or 'none'})")
        return prog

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
        try:
            with replacing(self.path) as tmp:   # a failed write (a full disk) leaves no partial file
                tmp.write_text(json.dumps(self.data, indent=1), encoding="utf-8")
        except OSError as exc:
            if exc.filename is None:      # write() errors carry no path: name the file being written
                raise OSError(exc.errno, exc.strerror or str(exc), str(self.path)) from exc
            raise
