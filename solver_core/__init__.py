"""trifocal solver core: calibrated trifocal variety, path tracking, minimal problems."""

import hashlib as _hashlib
import os as _os
from pathlib import Path as _Path

__version__ = "0.1.0"

# The modules that hold numba kernels. numba's cache checks only the file that defines
# a kernel, so a kernel that calls another module's (depth_tracker → real_tracker) would
# keep running the callee's old code after that file changed. The kernels' cache lives
# in a directory named by the hash of all these files instead: any change to one of
# them compiles everything afresh (once), and a checkout never runs stale kernels.
KERNEL_MODULES = ("anchors", "bundle", "clock", "depth_tracker", "pose_tracker", "real_checks",
                  "real_tracker", "refine", "scoring", "system", "tracker", "triangle_tracker")


def kernel_source_hash() -> str:
    """sha256 (16 hex digits) of the kernel modules' sources."""
    h = _hashlib.sha256()
    here = _Path(__file__).parent
    for name in KERNEL_MODULES:
        h.update(name.encode())
        h.update((here / f"{name}.py").read_bytes())
    return h.hexdigest()[:16]


def _numba_cache_dir():
    """Point numba's cache at $XDG_CACHE_HOME/trifocal/numba/<kernel_source_hash>
    unless NUMBA_CACHE_DIR is set (the image sets its own: its sources never change).
    Must run before numba is imported, which every kernel module does after this."""
    if "NUMBA_CACHE_DIR" in _os.environ:
        return
    base = _Path(_os.environ.get("XDG_CACHE_HOME") or _Path.home() / ".cache")
    path = base / "trifocal" / "numba" / kernel_source_hash()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:  # not writable: numba's default (next to the sources), as before
        return
    _os.environ["NUMBA_CACHE_DIR"] = str(path)


_numba_cache_dir()


def estimate(points=None, lines=None, intrinsics=None, options=None, progress=None):
    """Robust estimation of three calibrated cameras (solver_core.estimation.estimate;
    imported on first use: the service imports this package without the kernels)."""
    from .estimation import estimate as _estimate

    return _estimate(points, lines, intrinsics, options, progress)
