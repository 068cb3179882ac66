"""The HTML report rendered in headless Chromium: a non-trivial page and no broken image."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from dem_lab.reports import build_report
from matplotlib import image

try:
    import report_fixtures as rf
except ModuleNotFoundError:      # tests/ collected as a package
    from tests import report_fixtures as rf

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed")


def _chromium(page: Path, *args: str) -> str:
    with tempfile.TemporaryDirectory() as profile:
        out = subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", "--virtual-time-budget=5000", *args, page.resolve().as_uri()],
            capture_output=True, text=True, timeout=90)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = rf.write_programme(tmp_path_factory.mktemp("html"), omit=("shear_cs", "wet_shear_cs", "wet_iso_Ps5"))
    lab = rf.write_lab_csv(d / "lab_synthetic.csv")
    return build_report(d, [lab])


def _broken(dom: str) -> int:
    m = re.search(r'<body[^>]*data-broken-images="(\d+)"', dom)
    assert m, "the page's load handler did not run"
    return int(m.group(1))


def test_screenshot_is_non_trivial(report, tmp_path):
    shot = tmp_path / "shot.png"
    _chromium(report, "--window-size=1280,4000", f"--screenshot={shot}")
    px = image.imread(shot)[..., :3]
    assert px.shape[:2] == (4000, 1280)
    assert px.std() > 0.05
    assert len(np.unique((px[::4, ::4] * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 100


def test_no_broken_images(report):
    dom = _chromium(report, "--dump-dom")
    assert _broken(dom) == 0
    srcs = re.findall(r'<img[^>]*src="([^"]+)"', dom)
    assert srcs
    for s in srcs:
        if s.startswith("data:"):
            assert base64.b64decode(s.split(",", 1)[1])[:4] == b"\x89PNG"
        else:
            assert (report.parent / s).exists(), s
    for href in re.findall(r'href="([^":#]+)"', dom):
        assert (report.parent / href).exists(), href


def test_broken_image_is_detected(report, tmp_path):
    bad = tmp_path / "bad.html"
    bad.write_text(re.sub(r'src="data:image/png;base64,[^"]+"', 'src="data:image/png;base64,AAAA"',
                          report.read_text(), count=1))
    assert _broken(_chromium(bad, "--dump-dom")) == 1
