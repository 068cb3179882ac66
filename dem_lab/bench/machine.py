"""What every benchmark result says about the machine and the run: CPU, versions, threading layer.

Performance figures are only comparable on one machine at one time; each bench JSON therefore
carries :func:`machine_info` (docs/benchmarks.md, "Methods"). ``threading_layer`` is the layer
Numba has loaded (``dem_lab.core.threading_layer``, which loads it if nothing ran in parallel
yet): on TBB or ``workqueue`` the parallel step kernel does not scale and
``Simulation(threads=n)`` steps on the calling thread (``core.parallel``).
"""

from __future__ import annotations

import datetime
import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, as ``lscpu`` shows it), else the platform's name."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict:
    """CPU model and count, Python, Numba and NumPy versions, Numba's threading layer and thread
    count, the load average and the UTC date."""
    import numba
    import numpy as np

    from ..core import threading_layer

    return {"cpu": cpu_model(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "numba": numba.__version__, "numpy": np.__version__, "threading_layer": threading_layer(),
            "numba_threads": numba.get_num_threads(), "load_average": list(os.getloadavg()),
            "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")}
