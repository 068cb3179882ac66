"""Writing a file whole or not at all: every file dem-lab writes for later reading (result files,
specimens, the run manifest, calibration checkpoints, cached benchmark scenes) goes to a temporary
file beside it, then ``os.replace`` puts it in place, which is atomic within one directory. A run
killed while writing, or a full disk, leaves the previous file (or none), never half of one.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


@contextlib.contextmanager
def replacing(path, suffix: str = ""):
    """Yield the temporary path ``<name>.<pid>.tmp`` (plus ``suffix``, for writers that insist on their
    own extension, such as ``np.savez``) beside ``path`` to write to; when the block ends without an
    error it replaces ``path``. The temporary file is removed whatever happens; a failure to remove it
    never hides the error of the write."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
