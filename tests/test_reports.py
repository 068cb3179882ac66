"""The reports layer on SYNTHETIC result files (tests/report_fixtures.py): figures, claims, lab CSV, CLI."""

from __future__ import annotations

import argparse
import ast
import base64
import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from dem_lab.reports import cli, evaluate, load_claims, load_programme, read_lab_csv
from dem_lab.reports.claims import FAILS, HOLDS, NOT_RUN, interior_maximum
from dem_lab.reports.figures import FIGURES
from dem_lab.reports.labdata import LabDataError
from dem_lab.reports.records import Test as ReportTest

try:
    import report_fixtures as rf
except ModuleNotFoundError:      # tests/ collected as a package
    from tests import report_fixtures as rf

ROOT = Path(__file__).resolve().parents[1]
CLAIMS = load_claims()
IDS = [c.id for c in CLAIMS]
LAB_NEVER = {"s42_bonding_stress", "f11_contacts_increase", "f11_rho_increases", "f12_more_anisotropic",
             "f12_rho_increases", "f13_similar_to_unwetted", "c3"}   # need DEM attrs or fabric


@pytest.fixture(scope="session")
def paper(tmp_path_factory):
    """Paper-trend programme, SYNTHETIC lab CSV, and the report built through the CLI."""
    d = rf.write_programme(tmp_path_factory.mktemp("paper"), trend=1)
    lab = rf.write_lab_csv(d.parent / "lab_synthetic.csv", trend=1)
    out = d.parent / "report"
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    assert cli.main(parser.parse_args([str(d), "--lab", str(lab), "--out", str(out)])) == 0
    return d, lab, out


@pytest.fixture(scope="session")
def flipped(tmp_path_factory):
    """Verdicts on the reversed-trend programme and lab CSV."""
    d = rf.write_programme(tmp_path_factory.mktemp("flipped"), trend=-1)
    lab = rf.write_lab_csv(d.parent / "lab_flipped.csv", trend=-1)
    return evaluate(CLAIMS, load_programme(d).tests), evaluate(CLAIMS, read_lab_csv(lab))


def _verdicts(report_dir: Path) -> dict:
    return json.loads((report_dir / "claims.json").read_text())


# -- the fixture follows docs/results.md --------------------------------------------------------------

def test_fixture_has_every_variable_of_results_md(paper):
    names = set(re.findall(r"^\| `(\w+)`", (ROOT / "docs" / "results.md").read_text(), re.M))
    names -= {"record", "angle", "snapshot", "particle", "contact", "wall"}      # dimensions
    import xarray as xr
    ds = xr.open_dataset(next(paper[0].glob("*.nc")), engine="netcdf4")
    assert names <= set(ds.variables), names - set(ds.variables)
    for k in names:
        # strings carry a long_name; numbers a unit too
        need = {"long_name"} if ds[k].dtype.kind in "OUS" else {"units", "long_name"}
        assert need <= set(ds[k].attrs), k
    ds.close()


# -- figures and HTML ---------------------------------------------------------------------------------

def test_every_figure_written_and_embedded(paper):
    _, _, out = paper
    page = (out / "index.html").read_text()
    for name in FIGURES:
        png = out / f"{name}.png"
        assert png.exists() and png.stat().st_size > 5000, name
        assert f'href="{name}.png"' in page
    srcs = re.findall(r'<img[^>]*src="([^"]+)"', page)
    assert len(srcs) == len(FIGURES)
    for s in srcs:
        assert s.startswith("data:image/png;base64,")
        assert base64.b64decode(s.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "figures.pdf").read_bytes()[:5] == b"%PDF-"
    assert "_figures_not_run" not in page and not _verdicts(out)["figures_not_run"]
    assert not re.search(r'<figure id="\w+"><figcaption>', page)


def test_report_labels_synthetic_data_and_states_kaolin_baseline(paper):
    page = (paper[2] / "index.html").read_text()
    assert "SYNTHETIC - not laboratory measurements" in page and "lab_synthetic.csv (SYNTHETIC)" in page
    assert "result files are synthetic test data" in page
    for condition in ("1.15 g/cm", "void ratio about 1.35", "about 50 %", "147 to 0 kPa", "p = 196 kPa"):
        assert condition in page


def test_missing_inputs_listed_as_not_run(tmp_path):
    d = rf.write_programme(tmp_path / "few", omit=("iso_", "wet_", "shear_cs"))
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    assert cli.main(parser.parse_args([str(d)])) == 0
    out = d / "report"
    page = (out / "index.html").read_text()
    not_run = _verdicts(out)["figures_not_run"]
    assert set(not_run) == set(FIGURES) - {"fig8"}
    for name in not_run:
        assert f'<figure id="{name}"><figcaption><b>{name}</b>' in page and not (out / f"{name}.png").exists()
    assert (out / "fig8.png").exists()
    v = {k: r["verdict"] for k, r in _verdicts(out)["dem"].items()}
    assert v["f8_stronger_with_Ps"] == HOLDS and v["k41_strength_increases_with_suction"] == HOLDS
    assert all(v[k] == NOT_RUN for k in IDS if k not in ("f8_stronger_with_Ps", "k41_strength_increases_with_suction",
                                                          "s42_bonding_stress"))


def test_empty_directory_all_not_run(tmp_path):
    res = evaluate(CLAIMS, load_programme(tmp_path).tests)
    assert {r.verdict for r in res.values()} == {NOT_RUN}


# -- claims ---------------------------------------------------------------------------------------------

def test_claims_file_is_complete_and_table_lists_every_claim(paper):
    rows = tomllib.loads((ROOT / "reports" / "claims.toml").read_text())["claim"]
    assert len(IDS) == len(set(IDS)) == len(rows)
    for r in rows:
        assert r["source"] and r["text"] and r["evaluator"]
    sources = " ".join(r["source"] for r in rows)
    for s in ("Conclusion (1)", "Conclusion (2)", "Conclusion (3)", "Sec. 4.1", "Fig. 3", "Fig. 4", "Fig. 5",
              *(f"Fig. {n}" for n in ("6a", "6b", "7", "8", "9", "10", "11", "12", "13"))):
        assert s in sources, s
    page = (paper[2] / "index.html").read_text()
    for c in CLAIMS:
        assert f"<b>{c.id}</b>" in page
    assert set(_verdicts(paper[2])["dem"]) == set(IDS)


@pytest.mark.parametrize("claim", IDS)
def test_verdict_flips_with_trend(claim, paper, flipped):
    good = _verdicts(paper[2])["dem"][claim]["verdict"]
    bad = flipped[0][claim].verdict
    assert (good, bad) == (HOLDS, FAILS)


@pytest.mark.parametrize("claim", IDS)
def test_lab_csv_scored_on_the_same_claims(claim, paper, flipped):
    good = _verdicts(paper[2])["lab"]["lab_synthetic.csv"][claim]["verdict"]
    bad = flipped[1][claim].verdict
    assert (good, bad) == ((NOT_RUN, NOT_RUN) if claim in LAB_NEVER else (HOLDS, FAILS))


def _iso_wet(b: float, p: float, de: float) -> ReportTest:
    """A minimal isotropic wetting test in memory: compress to p, release P_s = b, lose de."""
    n = 4
    e = np.r_[np.full(n, 0.26), 0.26 - de * np.linspace(0.5, 1, 2)]
    rec = {"stage": ["compress"] * n + ["wet"] * 2, "stage_index": np.r_[np.zeros(n), 1, 1],
           "end_of_stage": np.r_[np.zeros(n - 1), 1, 0, 1], "p": np.r_[np.geomspace(p / 8, p, n), p, p],
           "q": np.zeros(n + 2), "stress_ratio": np.ones(n + 2), "eps1": np.zeros(n + 2), "eps3": np.zeros(n + 2),
           "epsv": np.zeros(n + 2), "e": e}
    return ReportTest(f"b{b}_p{p}", "DEM", rec, bond=np.r_[np.full(n, b), b / 2, 0.0], figures=frozenset({"6b"}),
                path="isotropic", wet_p=p)


@pytest.mark.parametrize(("de", "verdict"), [((0.002, 0.012, 0.004), HOLDS), ((0.002, 0.006, 0.012), FAILS),
                                             ((0.012, 0.006, 0.002), FAILS), ((0.01, 0.01, 0.01), FAILS)])
def test_interior_maximum_of_collapse(de, verdict):
    tests = [_iso_wet(5, p, d) for p, d in zip((2, 98, 1000), de, strict=True)]
    assert interior_maximum(tests, min_rise=0.1).verdict == verdict
    assert interior_maximum(tests[:2], min_rise=0.1).verdict == NOT_RUN


def test_claims_not_run_when_their_tests_are_omitted(tmp_path):
    d = rf.write_programme(tmp_path / "no6a", omit=("iso_Ps",))
    v = evaluate(CLAIMS, load_programme(d).tests)
    for k in ("f6a_converge_high_p", "f6a_yield_stress_increases", "f6b_after_collapse_on_saturated",
              "f6b_bcde_on_saturated", "f6b_max_near_yield"):
        assert v[k].verdict == NOT_RUN, k
    assert v["f6b_collapse_max_intermediate_p"].verdict == HOLDS


# -- lab CSV --------------------------------------------------------------------------------------------

GOOD_HEADER = "test_id,stage,p [kPa],q [kPa],s [kPa],e [1],eps1 [%],eps3 [%],epsv [%]"
GOOD_ROW = "T1,compress,20,0,147,1.35,0.1,0.1,0.3"


def test_lab_csv_units_are_converted(tmp_path):
    f = tmp_path / "ok.csv"
    f.write_text("# SYNTHETIC\ntest_id,stage,p [MPa],q [Pa],s [kPa],e [-],eps1 [1],eps3 [%],epsv [1]\n"
                 "T1,compress,0.02,1000,147,1.3,0.01,1,\n")
    (t,) = read_lab_csv(f)
    assert t.synthetic and t.rec["p"][0] == pytest.approx(20) and t.rec["q"][0] == pytest.approx(1)
    assert t.rec["eps3"][0] == pytest.approx(0.01) and np.isnan(t.rec["epsv"][0]) and t.bond[0] == 147


@pytest.mark.parametrize(("text", "row", "column", "why"), [
    (GOOD_HEADER.replace(",epsv [%]", "") + "\n" + GOOD_ROW.rsplit(",", 1)[0], 1, "epsv", "missing column"),
    (GOOD_HEADER.replace("p [kPa]", "p [psi]") + "\n" + GOOD_ROW, 1, "p [psi]", "unknown unit"),
    (GOOD_HEADER.replace("p [kPa]", "p") + "\n" + GOOD_ROW, 1, "p", "unknown unit"),
    (GOOD_HEADER + "\n" + GOOD_ROW + "\n" + GOOD_ROW.replace(",1.35,", ",abc,"), 3, "e [1]", "not a number"),
    ("# comment\n" + GOOD_HEADER + "\n" + GOOD_ROW.replace("compress", "soak"), 3, "stage", "unknown stage"),
    (GOOD_HEADER + "\n" + GOOD_ROW + "\n" + GOOD_ROW.replace(",20,", ",inf,"), 3, "p [kPa]", "not a finite"),
])
def test_bad_lab_csv_rejected_with_file_row_column(tmp_path, text, row, column, why):
    f = tmp_path / "bad_lab.csv"
    f.write_text(text + "\n")
    with pytest.raises(LabDataError) as exc:
        read_lab_csv(f)
    msg = str(exc.value)
    assert "bad_lab.csv" in msg and f"row {row}," in msg and f"column '{column}'" in msg and why in msg


def test_cli_rejects_bad_lab_csv(tmp_path, capsys):
    (tmp_path / "bad.csv").write_text(GOOD_HEADER + "\n" + GOOD_ROW.replace(",0.1,", ",x,", 1) + "\n")
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    assert cli.main(parser.parse_args([str(tmp_path), "--lab", str(tmp_path / "bad.csv")])) == 2
    assert "bad.csv: row 2, column 'eps1 [%]'" in capsys.readouterr().err


# -- layering -------------------------------------------------------------------------------------------

def test_reports_never_import_the_simulation():
    for f in (ROOT / "reports").glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for n in names:
                assert not re.match(r"(dem_lab\.)?(cell|core)\b", n) and "dem_lab.cell" not in n \
                    and "dem_lab.core" not in n, f"{f.name} imports {n}"
