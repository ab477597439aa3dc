"""Markdown of an OpenAPI document: endpoint and schema reference, the settings table,
JSON laid out for reading. Pure functions of plain data (no app, no I/O)."""

from __future__ import annotations

import json

_METHOD_ORDER = ("get", "post", "put", "patch", "delete")
_REF = "#/components/schemas/"


# ----------------------------------------------------------------------------------
# JSON and tables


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


def json_block(obj) -> list[str]:
    return ["```json", dumps(obj), "```"]


def _cell(text) -> str:
    if text is None or text == "":
        return ""
    return str(text).replace("|", "\\|").replace("\n", " ")


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


# ----------------------------------------------------------------------------------
# schema → text


def _num(x) -> str:
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return str(x)


def _ref_name(ref: str) -> str:
    return ref[len(_REF):] if ref.startswith(_REF) else ref


def link(name: str) -> str:
    return f"[{name}](#{name.lower()})"


def type_of(s: dict) -> str:
    """A short type: `string`, `array[number]`, `object<string, integer>`, refs linked."""
    if not s:
        return "any"
    if "$ref" in s:
        return link(_ref_name(s["$ref"]))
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


def _default(s: dict) -> str:
    return f"`{json.dumps(s['default'])}`" if "default" in s else ""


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


def operations(spec: dict):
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


def security(spec: dict) -> list[str]:
    """The security schemes, and the operations that need no key."""
    schemes = spec.get("components", {}).get("securitySchemes", {})
    out = [f"- security scheme `{n}`: {sc.get('type')} / {sc.get('scheme')}"
           f"{': ' + sc['description'] if sc.get('description') else ''}"
           for n, sc in sorted(schemes.items())]
    open_ops = [f"`{m.upper()} {p}`" for m, p, op in operations(spec) if not op.get("security")]
    return out + [f"- no authentication on: {', '.join(open_ops)}"]


def endpoint(spec: dict, method: str, path: str, op: dict) -> list[str]:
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
        out += table(["name", "in", "type", "required", "default", "constraints",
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
    out += table(["status", "description", "content", "headers"], rows) + [""]
    return out


def endpoints(spec: dict) -> list[str]:
    """A table of every operation, then one section per operation."""
    ops = list(operations(spec))
    out = table(["method", "path", "operation id", "summary"],
                [[m.upper(), f"`{p}`", f"`{op.get('operationId')}`", _cell(op.get("summary"))]
                 for m, p, op in ops]) + [""]
    for m, p, op in ops:
        out += endpoint(spec, m, p, op)
    return out


def schema(name: str, s: dict) -> list[str]:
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
            out += table(["field", "type", "required", "default", "constraints",
                          "description"], rows) + [""]
    else:
        out += [f"Type: {type_of(s)}", ""]
        c = constraints(s)
        if c:
            out += ["Constraints: " + "; ".join(c), ""]
    for i, ex in enumerate(s.get("examples", [])):
        out += [f"Example{f' {i + 1}' if len(s['examples']) > 1 else ''}:", ""] \
            + json_block(ex) + [""]
    return out


def schemas(spec: dict) -> list[str]:
    comps = spec.get("components", {}).get("schemas", {})
    return [line for name in sorted(comps) for line in schema(name, comps[name])]


def settings_table(settings_cls) -> list[str]:
    """Environment variable, default and meaning of each field of a pydantic-settings
    class (its defaults, never the environment's values)."""
    rows = []
    for name, f in settings_cls.model_fields.items():
        env = f.validation_alias if isinstance(f.validation_alias, str) \
            else settings_cls.model_config.get("env_prefix", "") + name.upper()
        computed = f.default_factory is not None  # its description says what it is
        default = "" if computed or f.default in (None, "") else f"`{json.dumps(f.default)}`"
        rows.append([f"`{env}`", default, _cell(f.description)])
    return table(["environment variable", "default", "meaning"], rows)
