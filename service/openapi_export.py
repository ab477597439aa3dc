"""Generate openapi/openapi.json and openapi/API.md from the app's OpenAPI document.

    python -m service.openapi_export            write both files
    python -m service.openapi_export --check    exit 1, naming each file that differs

openapi.json is `create_app(...).openapi()` (sorted keys, indent 2, trailing newline).
API.md is rendered from that document (endpoints, parameters, bodies, responses,
component schemas), plus generated sections: the server's limits (Settings), real
problem+json error bodies (the app called in-process, no Redis), and a worked example on
examples/example5.json whose result is a real solve (solver_core.solve, ~6 s), shown
with one real and one complex solution, rounded. Nothing depends on the clock, on
randomness or on the environment: the job id, timestamps and solve time of the worked
example are fixed illustrative values (the document says so), the solve's seed is
derived from its data, and Settings are the defaults.

--check compares byte for byte, except a few tracker statistics of the worked example
that can differ between CPUs (see _VOLATILE); the spec and the certified counts do not.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC_FILE = Path("openapi") / "openapi.json"
DOC_FILE = Path("openapi") / "API.md"
EXAMPLE_FILE = Path("examples") / "example5.json"

BASE_URL = "http://localhost:8000"
# Illustrative values of the worked example (a real server makes up its own).
EXAMPLE_JOB_ID = "5b0c3f7e9a1d4e2f8c6b0a9d7e5f3c1a"
EXAMPLE_CREATED = "2026-01-01T12:00:00.000000Z"
EXAMPLE_STARTED = "2026-01-01T12:00:00.250000Z"
EXAMPLE_ENDED = "2026-01-01T12:00:06.250000Z"
EXAMPLE_SECONDS = 6.0
CAMERA_DIGITS = 6

_METHOD_ORDER = ("get", "post", "put", "patch", "delete")
_REF = "#/components/schemas/"


# ----------------------------------------------------------------------------------
# the document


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


# ----------------------------------------------------------------------------------
# schema → text


def _num(x) -> str:
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return str(x)


def _ref_name(ref: str) -> str:
    return ref[len(_REF):] if ref.startswith(_REF) else ref


def _anchor(name: str) -> str:
    return name.lower()


def _link(name: str) -> str:
    return f"[{name}](#{_anchor(name)})"


def type_of(s: dict) -> str:
    """A short type: `string`, `array[number]`, `object<string, integer>`, refs linked."""
    if not s:
        return "any"
    if "$ref" in s:
        return _link(_ref_name(s["$ref"]))
    if "anyOf" in s or "oneOf" in s:
        parts = [type_of(m) for m in s.get("anyOf", s.get("oneOf"))]
        return " \\| ".join(dict.fromkeys(parts))
    t = s.get("type")
    if t == "array":
        return f"array[{type_of(s.get('items', {}))}]"
    if t == "object":
        ap = s.get("additionalProperties")
        if isinstance(ap, dict) and ap:
            return f"object<string, {type_of(ap)}>"
        return "object"
    if isinstance(t, list):
        return " \\| ".join(t)
    return t or "any"


def _items(lo, hi) -> str | None:
    def n(k):
        return f"{k} item" + ("" if k == 1 else "s")

    if lo is not None and lo == hi:
        return f"exactly {n(lo)}"
    if lo is not None and hi is not None:
        return f"{lo}–{n(hi)}"
    if lo is not None:
        return f"at least {n(lo)}"
    if hi is not None:
        return f"at most {n(hi)}"
    return None


def constraints(s: dict) -> list[str]:
    """Constraints of a schema, those of its array items and union members included."""
    out = []
    if "anyOf" in s:
        for m in s["anyOf"]:
            if m.get("type") != "null":
                out += constraints(m)
    if "enum" in s:
        out.append("one of " + ", ".join(f"`{json.dumps(v)}`" for v in s["enum"]))
    if "const" in s:
        out.append(f"always `{json.dumps(s['const'])}`")
    for key, sym in (("minimum", "≥"), ("exclusiveMinimum", ">"), ("maximum", "≤"),
                     ("exclusiveMaximum", "<")):
        if key in s:
            out.append(f"{sym} {_num(s[key])}")
    if "minLength" in s or "maxLength" in s:
        out.append(f"length {s.get('minLength', 0)}–{s.get('maxLength', '∞')}")
    if "pattern" in s:
        out.append(f"pattern `{s['pattern']}`")
    n = _items(s.get("minItems"), s.get("maxItems"))
    if n:
        out.append(n)
    if s.get("type") == "array" and isinstance(s.get("items"), dict):
        it = s["items"]
        inner = constraints(it)
        if it.get("description"):
            inner.append(it["description"])
        if inner:
            out.append("each item: " + "; ".join(inner))
    return out


def _cell(text) -> str:
    if text is None or text == "":
        return ""
    return str(text).replace("|", "\\|").replace("\n", " ")


def _default(s: dict) -> str:
    return f"`{json.dumps(s['default'])}`" if "default" in s else ""


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def _content_text(content: dict) -> str:
    if not content:
        return "(no body)"
    parts = []
    for media, body in sorted(content.items()):
        schema = body.get("schema")
        parts.append(f"`{media}`: " + (type_of(schema) if schema is not None
                                       else "(no schema given)"))
    return "; ".join(parts)


# ----------------------------------------------------------------------------------
# sections


def _operations(spec: dict):
    """(method, path, operation) in the app's route order, methods in a fixed order."""
    for path, ops in spec["paths"].items():
        for m in _METHOD_ORDER:
            if m in ops:
                yield m, path, ops[m]


def _security_text(spec: dict, op: dict) -> str:
    sec = op.get("security")
    if not sec:
        return "none"
    schemes = spec.get("components", {}).get("securitySchemes", {})
    names = sorted({n for req in sec for n in req})
    return ", ".join(f"`{n}` ({schemes.get(n, {}).get('scheme', '?')})" for n in names) \
        + " when the server has API keys (see Authentication)"


def render_endpoint(spec: dict, method: str, path: str, op: dict) -> list[str]:
    out = [f"### {method.upper()} {path}", ""]
    out += [f"- operation id: `{op.get('operationId')}`",
            f"- summary: {op.get('summary', '')}",
            f"- tags: {', '.join(op.get('tags', [])) or 'none'}",
            f"- authentication: {_security_text(spec, op)}", ""]
    if op.get("description"):
        out += [op["description"].strip(), ""]
    params = op.get("parameters", [])
    if params:
        out += ["Parameters:", ""]
        rows = []
        for p in params:
            s = p.get("schema", {})
            rows.append([f"`{p['name']}`", p["in"], type_of(s),
                         "yes" if p.get("required") else "no", _default(s),
                         _cell("; ".join(constraints(s))),
                         _cell(p.get("description") or s.get("description"))])
        out += _table(["name", "in", "type", "required", "default", "constraints",
                       "description"], rows) + [""]
    body = op.get("requestBody")
    if body:
        req = "required" if body.get("required") else "optional"
        out += [f"Request body ({req}): {_content_text(body.get('content', {}))}", ""]
    out += ["Responses:", ""]
    rows = []
    for code in sorted(op.get("responses", {})):
        r = op["responses"][code]
        hdrs = ", ".join(f"`{h}`" for h in sorted(r.get("headers", {})))
        rows.append([f"`{code}`", _cell(r.get("description")),
                     _cell(_content_text(r.get("content", {}))), hdrs])
    out += _table(["status", "description", "content", "headers"], rows) + [""]
    return out


def render_schema(name: str, s: dict) -> list[str]:
    out = [f"### {name}", ""]
    if s.get("description"):
        out += [s["description"].strip(), ""]
    if s.get("type") == "object" or "properties" in s:
        extra = s.get("additionalProperties")
        note = ("no other fields are accepted" if extra is False
                else "other fields may appear" if extra in (None, True) else "")
        out += [f"Object; {note}." if note else "Object.", ""]
        required = set(s.get("required", []))
        rows = []
        for field, fs in s.get("properties", {}).items():
            rows.append([f"`{field}`", type_of(fs), "yes" if field in required else "no",
                         _default(fs), _cell("; ".join(constraints(fs))),
                         _cell(fs.get("description"))])
        if rows:
            out += _table(["field", "type", "required", "default", "constraints",
                           "description"], rows) + [""]
    else:
        out += [f"Type: {type_of(s)}", ""]
        c = constraints(s)
        if c:
            out += ["Constraints: " + "; ".join(c), ""]
    for i, ex in enumerate(s.get("examples", [])):
        out += [f"Example{f' {i + 1}' if len(s['examples']) > 1 else ''}:", "",
                "```json", dumps(ex), "```", ""]
    return out


def render_settings() -> list[str]:
    from .config import Settings

    rows = []
    for name, f in Settings.model_fields.items():
        env = f.validation_alias if isinstance(f.validation_alias, str) \
            else "TRIFOCAL_" + name.upper()
        default = "" if f.default in (None, "") else f"`{json.dumps(f.default)}`"
        rows.append([f"`{env}`", default, _cell(f.description)])
    return _table(["environment variable", "default", "meaning"], rows)


# ----------------------------------------------------------------------------------
# generated examples


async def _asgi_call(app, method: str, path: str, body: bytes = b"",
                     headers: tuple = ()) -> tuple[int, dict, bytes]:
    """One in-process HTTP request to an ASGI app (no server, no httpx)."""
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
             "method": method, "scheme": "http", "path": path, "raw_path": path.encode(),
             "root_path": "", "query_string": b"", "client": ("127.0.0.1", 50000),
             "server": ("localhost", 8000),
             "headers": [(b"host", b"localhost:8000"), (b"content-type", b"application/json"),
                         (b"content-length", str(len(body)).encode()), *headers]}
    sent = False
    status, hdrs, chunks = 0, {}, []

    async def receive():
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return {"type": "http.disconnect"}

    async def send(msg):
        nonlocal status
        if msg["type"] == "http.response.start":
            status = msg["status"]
            hdrs.update({k.decode(): v.decode() for k, v in msg.get("headers", [])})
        elif msg["type"] == "http.response.body":
            chunks.append(msg.get("body", b""))

    await app(scope, receive, send)
    return status, hdrs, b"".join(chunks)


def error_examples(payload: dict) -> list[tuple[str, int, str, dict]]:
    """Real problem+json bodies: (what, status, content type, body)."""
    bad = json.loads(json.dumps(payload))
    bad["correspondences"][3]["views"][2] = [0, 0, 0]
    cases = [("POST /v1/jobs with a zero vector in correspondences[3].views[2]",
              build_app(), "POST", "/v1/jobs", json.dumps(bad).encode(), ()),
             ("POST /v1/jobs with a string where a number belongs",
              build_app(), "POST", "/v1/jobs",
              b'{"correspondences": [{"type": "PPP", "views": [["1", 2], [1, 2], [1, 2]]}]}',
              ()),
             ("GET /v1/jobs/{id} without a key, on a server with TRIFOCAL_API_KEYS set",
              build_app(api_keys="example-key"), "GET", "/v1/jobs/" + EXAMPLE_JOB_ID, b"",
              ())]
    out = []
    for what, app, method, path, body, headers in cases:
        status, hdrs, raw = asyncio.run(_asgi_call(app, method, path, body, headers))
        shown = {k: hdrs[k] for k in sorted(hdrs) if k in ("content-type", "www-authenticate")}
        out.append((what, status, shown, json.loads(raw)))
    return out


def _ceil_pow10(x: float) -> float:
    if not x or not math.isfinite(x) or x <= 0:
        return x
    return float(f"1e{math.ceil(math.log10(x) - 1e-12)}")


def _round_nested(v, digits: int):
    if isinstance(v, float):
        return round(v, digits) + 0.0  # + 0.0: no "-0.0"
    if isinstance(v, list):
        return [_round_nested(x, digits) for x in v]
    return v


def solve_example(payload_text: str) -> dict:
    """The stored result of the worked example: the payload as the API validates it
    (SolveRequest, then the dump the worker receives) solved by solver_core."""
    from solver_core.solve import solve

    from .schemas import SolveRequest

    payload = SolveRequest.model_validate_json(payload_text).model_dump(exclude_none=True)
    return solve(payload).to_json()


def _rounded(s: dict) -> dict:
    s = dict(s)
    s["cameras"] = _round_nested(s["cameras"], CAMERA_DIGITS)
    if s.get("cameras_imag") is not None:
        s["cameras_imag"] = _round_nested(s["cameras_imag"], CAMERA_DIGITS)
    s["residual"] = _ceil_pow10(s["residual"])
    return s


def shown_result(result: dict) -> dict:
    """The result as API.md shows it: one real and one complex solution, rounded, the
    others elided (in their place, a string saying how many).

    The server lists real solutions first, each group by residual; residuals ~1e-16 are
    rounding noise, so that order (unlike the set) may differ between machines. The
    solution shown of each group is therefore the first by its rounded cameras."""
    r = json.loads(json.dumps(result))
    sols = r["solutions"]
    shown = []
    for real in (True, False):
        group = [_rounded(s) for s in sols if bool(s["real"]) == real]
        if not group:
            continue
        shown.append(min(group, key=lambda s: (s["cameras"], s["cameras_imag"] or [])))
        if len(group) > 1:
            shown.append(f"... {len(group) - 1} more {'real' if real else 'complex'} "
                         f"solution{'s' if len(group) > 2 else ''} (left out of this "
                         "document)")
    r["solutions"] = shown
    if "seconds" in r.get("stats", {}):
        r["stats"]["seconds"] = EXAMPLE_SECONDS
    return r


def job_bodies(result: dict) -> tuple[dict, dict]:
    """(202 body of POST /v1/jobs, 200 body of GET /v1/jobs/{id} once finished), as the
    API's JobPublic model serialises them."""
    from .config import Settings
    from .schemas import JobPublic

    retries = Settings.model_fields["retries"].default
    common = {"id": EXAMPLE_JOB_ID, "problem": result["problem"],
              "input_problem": result["input_problem"], "created_at": EXAMPLE_CREATED,
              "retries_left": retries, "batch_id": None, "error": None}
    queued = JobPublic(**common, status="queued", started_at=None, ended_at=None,
                       attempts=0, progress={"stage": "queued"}, deduplicated=False,
                       result=None)
    finished = JobPublic(**common, status="finished", started_at=EXAMPLE_STARTED,
                         ended_at=EXAMPLE_ENDED, attempts=1,
                         progress={"stage": "done", "paths": result["stats"].get("paths")},
                         deduplicated=False, result=result)
    return queued.model_dump(mode="json"), finished.model_dump(mode="json")


# ----------------------------------------------------------------------------------
# API.md


def dumps(v, level: int = 0, width: int = 96) -> str:
    """JSON, indented by 2, with arrays of numbers (and arrays of those) on one line
    when they fit in `width` characters: matrices read as rows."""
    pad, end = "  " * (level + 1), "  " * level
    if isinstance(v, dict):
        if not v:
            return "{}"
        return "{\n" + ",\n".join(f"{pad}{json.dumps(k, ensure_ascii=False)}: "
                                  f"{dumps(x, level + 1, width)}" for k, x in v.items()) \
            + "\n" + end + "}"
    if isinstance(v, list):
        if not v:
            return "[]"
        flat = json.dumps(v, ensure_ascii=False, separators=(", ", ": "))
        if "{" not in flat and len(pad) + len(flat) <= width:
            return flat
        return "[\n" + ",\n".join(pad + dumps(x, level + 1, width) for x in v) \
            + "\n" + end + "]"
    return json.dumps(v, ensure_ascii=False)


def _json_block(obj) -> list[str]:
    return ["```json", dumps(obj), "```"]


def render_markdown(spec: dict, payload_text: str, result: dict,
                    errors: list[tuple[str, int, dict, dict]]) -> str:
    info = spec["info"]
    schemas = spec.get("components", {}).get("schemas", {})
    schemes = spec.get("components", {}).get("securitySchemes", {})
    ops = list(_operations(spec))
    open_ops = [f"`{m.upper()} {p}`" for m, p, op in ops if not op.get("security")]
    L = ["# trifocal HTTP API", "",
         "<!-- Generated by `python -m service.openapi_export` from the OpenAPI document "
         "(openapi/openapi.json); do not edit by hand. `--check` fails on drift. -->", "",
         f"{info['title']} {info['version']}, OpenAPI {spec['openapi']}. "
         "The machine-readable spec is [openapi.json](openapi.json); a running server also "
         "serves it at `/openapi.json` (Swagger UI at `/docs`).", "",
         info.get("description", "").strip(), "",
         "## Contents", "",
         "- [Conventions](#conventions): errors, authentication, limits",
         "- [Endpoints](#endpoints)",
         "- [Schemas](#schemas)",
         "- [Worked example: Example 5](#worked-example-example-5)",
         "- [curl](#curl)", ""]

    # conventions
    L += ["## Conventions", "", "### Errors", "",
          "Every error is an RFC 9457 problem details object, sent as "
          "`application/problem+json` (schema " + _link("ProblemDetails") + "): `type` "
          "(`about:blank`), `title`, `status`, `detail` (a readable sentence), `instance` "
          "(the request path) and, for invalid input (422), `errors`: one `{loc, msg}` per "
          "invalid element, `loc` naming it as `correspondences[3].views[2]`. A response "
          "never contains a traceback, a file path or a Redis address. Statuses: 401 (no "
          "valid API key; with `WWW-Authenticate: Bearer`), 404 (unknown, expired or "
          "another key's job or batch), 409 (the job's state forbids it), 413 (body too "
          "large), 422 (invalid input), 429 (queue full; `Retry-After`), 503 (Redis "
          "unavailable; `Retry-After`), 500 (internal error, logged by the server).", "",
          "Real bodies, produced by the app in-process while this document was generated:",
          ""]
    for what, status, hdrs, body in errors:
        L += [f"{what}: `{status}`, " + ", ".join(f"`{k}: {v}`" for k, v in hdrs.items()),
              ""] + _json_block(body) + [""]
    L += ["### Authentication", "",
          "Optional bearer API keys. The server reads `TRIFOCAL_API_KEYS`, a comma-separated "
          "list of keys; empty or unset, no authentication is required (only sensible on "
          "loopback; `trifocal serve` refuses a non-loopback bind without keys). With keys "
          "set, every operation whose authentication is listed below needs "
          "`Authorization: Bearer <key>` (else 401). Each key is its own namespace: jobs "
          "and batches created with one key are invisible (404) with another, and "
          "deduplication happens within one key's jobs.", ""]
    for n, sc in sorted(schemes.items()):
        L += [f"- security scheme `{n}`: {sc.get('type')} / {sc.get('scheme')}"
              f"{': ' + sc['description'] if sc.get('description') else ''}"]
    L += [f"- no authentication on: {', '.join(open_ops)}", ""]
    L += ["### Limits and configuration", "",
          "Server settings (environment variables) and their defaults; the limits answer "
          "with 413 (body size), 422 (batch size, time limit) or 429 (queue full).", ""]
    L += render_settings() + [""]

    # endpoints
    L += ["## Endpoints", ""]
    L += _table(["method", "path", "operation id", "summary"],
                [[m.upper(), f"`{p}`", f"`{op.get('operationId')}`",
                  _cell(op.get("summary"))] for m, p, op in ops]) + [""]
    for m, p, op in ops:
        L += render_endpoint(spec, m, p, op)

    # schemas
    L += ["## Schemas", "",
          "Component schemas of the spec (`#/components/schemas/<name>`).", ""]
    for name in sorted(schemas):
        L += render_schema(name, schemas[name])

    # worked example
    queued, finished = job_bodies(result)
    n_sol = result["n_solutions"]
    L += ["## Worked example: Example 5", "",
          f"Kileel's Example 5 ([examples/example5.json](../{EXAMPLE_FILE.as_posix()})), "
          f"problem `{result['problem']}`: {n_sol} complex solutions, {result['n_real']} "
          f"real. The result below is real output of the solver on this payload "
          f"(method `{result['stats'].get('method')}`, seed derived from the data, so "
          "every run gives the same answer); the job id and the timestamps are fixed "
          "illustrative values (a server makes up its own), as is `stats.seconds` "
          f"({EXAMPLE_SECONDS:g}). For readability two of the {n_sol} solutions are "
          "shown, a real one and a complex one (the others are replaced by a string "
          f"saying how many), camera entries are rounded to {CAMERA_DIGITS} decimals "
          "and residuals are rounded up to a power of ten; the server sends every "
          "solution, real ones first, each group ordered by residual, at full precision.",
          "",
          "1. Submit the instance: `POST /v1/jobs` with this body:", ""]
    L += ["```json", payload_text.strip(), "```", ""]
    L += [f"   Response `202 Accepted`, `Location: /v1/jobs/{EXAMPLE_JOB_ID}` "
          "(an identical earlier job would come back as `200` with "
          "`deduplicated: true`):", ""]
    L += _json_block(queued) + [""]
    L += [f"2. Poll `GET /v1/jobs/{EXAMPLE_JOB_ID}` until `status` is `finished` (or "
          "`failed`/`cancelled`). Once finished, `200`:", ""]
    L += _json_block(finished) + [""]
    L += ["   `result` is the pinned solve output (README, \"Output (pinned)\"). Large "
          "results: `?real_only=true` keeps the real solutions only (the counts stay), "
          "`?result=false` leaves the result out, and "
          f"`GET /v1/jobs/{{job_id}}/solutions?cursor=0&limit=100` pages through all "
          f"{n_sol}.", ""]

    # curl
    L += ["## curl", "",
          f"With a server at `{BASE_URL}` (`trifocal serve`, or `docker compose up`); "
          "leave out the Authorization header when the server has no API keys.", "",
          "```bash",
          f"export TRIFOCAL_URL={BASE_URL}",
          "export AUTH=\"Authorization: Bearer $TRIFOCAL_API_KEY\"", "",
          "# the 66 minimal problems",
          "curl -s $TRIFOCAL_URL/v1/problems", "",
          "# queue one instance; the job id comes back (also in the Location header)",
          "JOB=$(curl -s -H \"$AUTH\" -H 'Content-Type: application/json' \\",
          f"       --data @{EXAMPLE_FILE.as_posix()} $TRIFOCAL_URL/v1/jobs "
          "| python3 -c 'import json,sys; print(json.load(sys.stdin)[\"id\"])')", "",
          "# status, then the result once finished (real solutions only)",
          "curl -s -H \"$AUTH\" \"$TRIFOCAL_URL/v1/jobs/$JOB?real_only=true\"", "",
          "# every solution, 50 per page (next_cursor is null on the last page)",
          "curl -s -H \"$AUTH\" \"$TRIFOCAL_URL/v1/jobs/$JOB/solutions?cursor=0&limit=50\"",
          "",
          "# solve and wait up to 30 s: 200 with the result, or 202 with the job to poll",
          "curl -s -H \"$AUTH\" -H 'Content-Type: application/json' \\",
          f"     --data @{EXAMPLE_FILE.as_posix()} \"$TRIFOCAL_URL/v1/solve?wait_s=30\"", "",
          "# a batch: job ids in input order, then results a page at a time",
          "BATCH=$(python3 -c 'import json; p=json.load(open(\"examples/example5.json\")); "
          "print(json.dumps({\"items\": [p, p]}))' \\",
          "  | curl -s -H \"$AUTH\" -H 'Content-Type: application/json' --data @- "
          "$TRIFOCAL_URL/v1/batches \\",
          "  | python3 -c 'import json,sys; print(json.load(sys.stdin)[\"id\"])')",
          "curl -s -H \"$AUTH\" \"$TRIFOCAL_URL/v1/batches/$BATCH/results?limit=20\"", "",
          "# cancel a job that has not finished (409 once it has ended)",
          "curl -s -X DELETE -H \"$AUTH\" $TRIFOCAL_URL/v1/jobs/$JOB", "",
          "# health, readiness (503 without a live worker), Prometheus metrics",
          "curl -s $TRIFOCAL_URL/healthz; curl -s $TRIFOCAL_URL/readyz; "
          "curl -s $TRIFOCAL_URL/metrics",
          "```", ""]
    while L and L[-1] == "":
        L.pop()
    return "\n".join(L) + "\n"


# ----------------------------------------------------------------------------------
# files


def generate(root: Path = ROOT) -> dict[Path, str]:
    """{relative path: text} of both generated files (runs the example solve)."""
    spec = build_spec()
    payload_text = (root / EXAMPLE_FILE).read_text()
    result = shown_result(solve_example(payload_text))
    errors = error_examples(json.loads(payload_text))
    return {SPEC_FILE: spec_text(spec),
            DOC_FILE: render_markdown(spec, payload_text, result, errors)}


# Values of the worked example that come from path tracking at the level of rounding
# errors (which paths end where, residuals ~1e-16): the same on one machine run to run,
# but BLAS kernels differ between CPUs. check() compares them masked; everything else,
# the spec and the certified counts (n_solutions, n_real, physical, tight, distinct)
# included, must match exactly.
_VOLATILE = re.compile(r'("(?:in_L_special|retried_paths|singular_near_solutions|residual)"'
                       r': )[^,\n]+|("path_status": )\{[^{}]*\}')
_EXAMPLE_HEADING = "\n## Worked example"


def comparable(rel: Path, text: str) -> str:
    """The text as check() compares it (API.md: machine-dependent values masked)."""
    if rel != DOC_FILE or _EXAMPLE_HEADING not in text:
        return text
    head, sep, tail = text.partition(_EXAMPLE_HEADING)
    return head + sep + _VOLATILE.sub(lambda m: (m.group(1) or m.group(2)) + "…", tail)


def check(root: Path = ROOT, generated: dict[Path, str] | None = None) -> list[str]:
    """One message per generated file whose committed copy under root differs (drift);
    [] when none. generated: the output of generate(), when already at hand."""
    problems = []
    for rel, text in (generated or generate(root)).items():
        path = root / rel
        if not path.exists():
            problems.append(f"{rel} is missing: run `python -m service.openapi_export`")
        elif comparable(rel, path.read_text(encoding="utf-8")) != comparable(rel, text):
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m service.openapi_export",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true",
                    help="write nothing; exit 1 if a committed file differs (drift)")
    ap.add_argument("--root", type=Path, default=ROOT, help="repository root")
    args = ap.parse_args(argv)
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
