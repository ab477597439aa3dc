"""trifocal solver core: calibrated trifocal variety, path tracking, minimal problems."""

__version__ = "0.1.0"


def estimate(points=None, lines=None, intrinsics=None, options=None, progress=None):
    """Robust estimation of three calibrated cameras (solver_core.estimation.estimate;
    imported on first use: the service imports this package without the kernels)."""
    from .estimation import estimate as _estimate

    return _estimate(points, lines, intrinsics, options, progress)
