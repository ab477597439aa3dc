"""trifocal solver core: calibrated trifocal variety, path tracking, minimal problems."""

__version__ = "0.1.0"
