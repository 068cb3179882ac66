"""Comparison reports: the seed paper's figures 6-13, a claims table and laboratory overlays, built from
result files only (``docs/results.md``; ``docs/reports.md``). Nothing here runs a simulation."""

from .claims import evaluate, load_claims
from .labdata import LabDataError, read_lab_csv
from .load import load_programme
from .report import build_report

__all__ = ["LabDataError", "build_report", "evaluate", "load_claims", "load_programme", "read_lab_csv"]
