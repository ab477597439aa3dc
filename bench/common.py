"""What the benchmarks share: an argument parser with --out, and one way to print and
write a result with its provenance (commit, command, machine, date)."""

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from solver_core.provenance import provenance  # noqa: E402


def parser(doc, **defaults):
    """argparse with the script's docstring as help, --out, and one --name option per
    keyword (its type and default from the value: size=300 gives --size N)."""
    ap = argparse.ArgumentParser(description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=None, help="also write the JSON result here")
    for name, value in defaults.items():
        ap.add_argument("--" + name.replace("_", "-"), type=type(value), default=value,
                        help=f"default {value}")
    return ap


def emit(result, out=None, markdown_path=None, render=None):
    """Print the result, provenance first, and write it to `out` when given; with
    markdown_path, also render(the printed result) there (the benchmark's table)."""
    text = json.dumps({"provenance": provenance(), **result}, indent=2)
    print(text)
    if out:
        Path(out).write_text(text + "\n")
    if markdown_path:
        Path(markdown_path).write_text(render(json.loads(text)))
    return text
