"""Generate openapi/openapi.json and openapi/API.md from the app and committed files.

    python -m service.openapi_export            write both files
    python -m service.openapi_export --check    exit 1, naming each file that differs

openapi.json is `create_app(...).openapi()` (sorted keys, indent 2, trailing newline).
API.md is openapi/GUIDE.md, a hand-written guide, with each `<!-- reference: NAME -->`
line replaced by what NAME generates: the endpoint and schema reference (from the
spec), the settings table (Settings' defaults), and the committed examples of
openapi/examples/ (real error bodies, kept honest by tests/svc/test_openapi.py; the
result of the worked example, produced once by `python -m worker.example`). Nothing
here runs a request or a solve, or reads the environment.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from . import api_reference as ref

ROOT = Path(__file__).resolve().parents[1]
SPEC_FILE = Path("openapi") / "openapi.json"
DOC_FILE = Path("openapi") / "API.md"
GUIDE_FILE = Path("openapi") / "GUIDE.md"
ERRORS_FILE = Path("openapi") / "examples" / "errors.json"
RESULT_FILE = Path("openapi") / "examples" / "example5_result.json"
EXAMPLE_FILE = Path("examples") / "example5.json"
# what generate() reads besides the app
INPUTS = (GUIDE_FILE, ERRORS_FILE, RESULT_FILE, EXAMPLE_FILE)

# Illustrative values of the worked example (a real server makes up its own).
EXAMPLE_JOB_ID = "5b0c3f7e9a1d4e2f8c6b0a9d7e5f3c1a"
EXAMPLE_CREATED = "2026-01-01T12:00:00.000000Z"
EXAMPLE_STARTED = "2026-01-01T12:00:00.250000Z"
EXAMPLE_ENDED = "2026-01-01T12:00:06.250000Z"

_MARKER = re.compile(r"^<!-- reference: ([a-z-]+) -->$")


def build_app(**settings):
    """The app with default settings (the environment is not read, so the output does not
    depend on it), on a Redis it never connects to: no request here touches Redis."""
    from .app import create_app
    from .config import Settings

    fields = {"redis_url": "redis://127.0.0.1:6379/15", **settings}
    return create_app(Settings.model_construct(**fields))


def build_spec() -> dict:
    # a JSON round trip: the document exactly as a client reads it (tuples → lists)
    return json.loads(json.dumps(build_app().openapi()))


def spec_text(spec: dict) -> str:
    return json.dumps(spec, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def job_bodies(result: dict) -> tuple[dict, dict]:
    """(202 body of POST /v1/jobs, 200 body of GET /v1/jobs/{id} once finished) of the
    worked example, as the API's JobPublic model serialises them."""
    from .config import Settings
    from .schemas import JobPublic

    common = {"id": EXAMPLE_JOB_ID, "problem": result["problem"],
              "input_problem": result["input_problem"], "created_at": EXAMPLE_CREATED,
              "retries_left": Settings.model_fields["retries"].default, "batch_id": None,
              "error": None}
    queued = JobPublic(**common, status="queued", started_at=None, ended_at=None,
                       attempts=0, progress={"stage": "queued"}, deduplicated=False,
                       result=None)
    finished = JobPublic(**common, status="finished", started_at=EXAMPLE_STARTED,
                         ended_at=EXAMPLE_ENDED, attempts=1,
                         progress={"stage": "done", "paths": result["stats"].get("paths")},
                         deduplicated=False, result=result)
    return queued.model_dump(mode="json"), finished.model_dump(mode="json")


def _error_examples(cases: list[dict]) -> list[str]:
    out = []
    for c in cases:
        hdrs = ", ".join(f"`{k}: {v}`" for k, v in c["headers"].items())
        out += [f"{c['what']}: `{c['status']}`, {hdrs}", ""] + ref.json_block(c["body"]) + [""]
    return out[:-1]


def references(spec: dict, root: Path) -> dict[str, list[str]]:
    """{marker name: lines} for every marker GUIDE.md may hold."""
    from .config import Settings

    info = spec["info"]
    payload = (root / EXAMPLE_FILE).read_text(encoding="utf-8").strip()
    result = json.loads((root / RESULT_FILE).read_text(encoding="utf-8"))
    queued, finished = job_bodies(result)
    return {
        "info": [f"{info['title']} {info['version']}, OpenAPI {spec['openapi']}. "
                 "The machine-readable spec is [openapi.json](openapi.json); a running "
                 "server also serves it at `/openapi.json` (Swagger UI at `/docs`).", "",
                 info.get("description", "").strip()],
        "errors": _error_examples(json.loads((root / ERRORS_FILE).read_text("utf-8"))),
        "security": ref.security(spec),
        "settings": ref.settings_table(Settings),
        "endpoints": ref.endpoints(spec)[:-1],
        "schemas": ref.schemas(spec)[:-1],
        "example-request": ["```json", payload, "```"],
        "example-queued": ref.json_block(queued),
        "example-finished": ref.json_block(finished),
    }


def render_markdown(spec: dict, root: Path = ROOT) -> str:
    """GUIDE.md with its reference markers filled in."""
    parts = references(spec, root)
    out = []
    for n, line in enumerate((root / GUIDE_FILE).read_text(encoding="utf-8").splitlines(), 1):
        m = _MARKER.match(line.strip())
        if m is None:
            out.append(line)
        elif m.group(1) in parts:
            out += parts[m.group(1)]
        else:
            raise ValueError(f"{GUIDE_FILE}:{n}: unknown reference {m.group(1)!r} "
                             f"(known: {', '.join(parts)})")
    return "\n".join(out).rstrip("\n") + "\n"


# ----------------------------------------------------------------------------------
# files


def generate(root: Path = ROOT) -> dict[Path, str]:
    """{relative path: text} of both generated files."""
    spec = build_spec()
    return {SPEC_FILE: spec_text(spec), DOC_FILE: render_markdown(spec, root)}


def check(root: Path = ROOT, generated: dict[Path, str] | None = None) -> list[str]:
    """One message per generated file whose committed copy under root differs (drift);
    [] when none. generated: the output of generate(), when already at hand."""
    problems = []
    for rel, text in (generated or generate(root)).items():
        path = root / rel
        if not path.exists():
            problems.append(f"{rel} is missing: run `python -m service.openapi_export`")
        elif path.read_text(encoding="utf-8") != text:
            problems.append(f"{rel} is out of date (it differs from what the app generates):"
                            f" run `python -m service.openapi_export` and commit it")
    return problems


def write(root: Path = ROOT) -> list[Path]:
    written = []
    for rel, text in generate(root).items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
            written.append(rel)
    return written


def generator_parser(module, doc, check_help):
    """The command line of a generator of committed files (this module, worker.example):
    `python -m MODULE [--check] [--root DIR]`."""
    ap = argparse.ArgumentParser(prog=f"python -m {module}", description=doc.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help=check_help)
    ap.add_argument("--root", type=Path, default=ROOT, help="repository root")
    return ap


def main(argv=None) -> int:
    args = generator_parser("service.openapi_export", __doc__,
                            "write nothing; exit 1 if a committed file differs (drift)"
                            ).parse_args(argv)
    if args.check:
        problems = check(args.root)
        for p in problems:
            print(p, file=sys.stderr)
        if not problems:
            print(f"{SPEC_FILE} and {DOC_FILE} are up to date")
        return 1 if problems else 0
    written = write(args.root)
    for rel in written:
        print(f"wrote {rel}")
    if not written:
        print(f"{SPEC_FILE} and {DOC_FILE} were already up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
