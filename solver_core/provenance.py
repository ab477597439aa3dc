"""Where a result came from: commit, command, machine and date, recorded in every
committed result file (results/) by the script that writes it."""

import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]


def commit():
    """The checkout's commit (short hash), with "-dirty" when tracked files other than
    results/ (the outputs themselves) differ from it; None outside a git checkout."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=_ROOT,
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no",
                                "--", ".", ":(exclude)results"],
                               cwd=_ROOT, capture_output=True, text=True,
                               check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("-dirty" if dirty else "")


def command(argv=None):
    """The command line that is running, as a user would type it."""
    argv = sys.argv if argv is None else argv
    prog = Path(argv[0])
    if prog.name == "trifocal" or prog.resolve() == _ROOT / "solver_core" / "cli.py":
        head = ["trifocal"]
    else:
        head = ["python", os.path.relpath(prog, _ROOT) if prog.is_absolute() else str(prog)]
    return shlex.join(head + list(argv[1:]))


def machine():
    return {"arch": platform.machine(), "cpus": len(os.sched_getaffinity(0)),
            "python": platform.python_version()}


def content_version(format_version, arrays):
    """"<format>-<12 hex>": a content hash of stored arrays, which identifies exactly
    which data produced an answer (witness set, start systems)."""
    import hashlib

    import numpy as np

    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return f"{format_version}-{h.hexdigest()[:12]}"


def provenance(argv=None):
    """{commit, command, machine, date}: what every result file records."""
    return {"commit": commit(), "command": command(argv), "machine": machine(),
            "date": time.strftime("%Y-%m-%d")}
