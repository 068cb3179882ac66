"""dem_lab.atomic.replacing: a file is written whole or not at all (module docstring)."""

import os

import numpy as np
import pytest

from dem_lab.atomic import replacing


def test_success_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("old")
    with replacing(path) as tmp:
        assert tmp.name == f"a.json.{os.getpid()}.tmp" and tmp.parent == tmp_path
        tmp.write_text("new")
        assert path.read_text() == "old"        # nothing replaced before the block ends
    assert path.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_a_failed_write_keeps_the_old_file_and_removes_the_half_written_one(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("old")
    with pytest.raises(OSError, match="disk full"), replacing(path) as tmp:
        tmp.write_text("half")
        raise OSError(28, "disk full")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_suffix_for_writers_that_insist_on_their_extension(tmp_path):
    path = tmp_path / "scene.npz"
    with replacing(path, suffix=".npz") as tmp:
        assert tmp.suffix == ".npz"
        np.savez(tmp, x=np.arange(3))
    assert np.load(path)["x"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.npz"]
