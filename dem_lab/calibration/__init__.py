"""Replay and calibration: the virtual cell on a laboratory test's own path, and the model fitted to it.

``replay`` turns each lab test of a CSV (docs/lab_csv.md) into a programme test and runs it with the
programme runner; ``calibrate`` fits model parameters to the replayed tests (docs/calibration.md).
This layer sits above ``paths`` (it runs programmes) and ``reports`` (it reads lab CSVs).
"""
