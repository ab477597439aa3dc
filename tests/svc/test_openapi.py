"""openapi/openapi.json and openapi/API.md: generated from the app, openapi/GUIDE.md
and the committed examples, no drift; the examples are what the app answers.

No Redis needed: the app is built on a Redis URL it never connects to.
"""

import json
import re
import shutil
import subprocess
import sys
import warnings

import pytest
from fastapi.routing import APIRoute

from service import openapi_export as ex
from service.schemas import JobPublic
from worker import example as worked

ROOT = ex.ROOT
PROBLEM_JSON = "application/problem+json"
PROBLEM_REF = "#/components/schemas/ProblemDetails"


@pytest.fixture(scope="module")
def generated():
    """Both files as the app generates them now (no solve: the example is committed)."""
    return ex.generate(ROOT)


@pytest.fixture(scope="module")
def app():
    return ex.build_app()


@pytest.fixture(scope="module")
def spec():
    return json.loads((ROOT / ex.SPEC_FILE).read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def doc():
    return (ROOT / ex.DOC_FILE).read_text(encoding="utf-8")


def _routes(app):
    """(full path, APIRoute) of every documented route. FastAPI ≥ 0.16x keeps included
    routers as a lazy node (original_router, include_context.prefix); older versions
    copy their routes into app.routes."""
    out = []

    def walk(routes, prefix):
        for r in routes:
            if isinstance(r, APIRoute):
                if r.include_in_schema:
                    out.append((prefix + r.path_format, r))
            elif hasattr(r, "original_router"):
                ctx = getattr(r, "include_context", None)
                if getattr(ctx, "include_in_schema", True):
                    walk(r.original_router.routes, prefix + getattr(ctx, "prefix", ""))

    walk(app.routes, "")
    assert out, "no routes found in the app"
    return out


def _ops(spec):
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            yield method, path, op


# -- (a) drift


def test_committed_spec_is_the_apps():
    """Fast and precise: openapi.json byte for byte (no solve involved)."""
    committed = (ROOT / ex.SPEC_FILE).read_text(encoding="utf-8")
    assert committed == ex.spec_text(ex.build_spec()), (
        f"{ex.SPEC_FILE} is out of date: run `python -m service.openapi_export`")


def test_no_drift(generated):
    problems = ex.check(ROOT, generated)
    assert problems == [], "\n".join(problems)


def _copy_tree(tmp_path):
    for rel in (ex.SPEC_FILE, ex.DOC_FILE, *ex.INPUTS):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, tmp_path / rel)
    return tmp_path


def test_check_names_the_file_that_drifted(generated, tmp_path):
    root = _copy_tree(tmp_path)
    assert ex.check(root, generated) == []
    spec = json.loads((root / ex.SPEC_FILE).read_text())
    spec["paths"]["/v1/jobs"]["post"]["summary"] = "edited by hand"
    (root / ex.SPEC_FILE).write_text(ex.spec_text(spec))
    problems = ex.check(root, generated)
    assert len(problems) == 1 and str(ex.SPEC_FILE) in problems[0]
    doc = (root / ex.DOC_FILE).read_text()
    (root / ex.DOC_FILE).write_text(doc.replace('"n_real": 18', '"n_real": 17'))
    problems = ex.check(root, generated)
    assert len(problems) == 2 and str(ex.DOC_FILE) in problems[1]
    (root / ex.DOC_FILE).unlink()
    assert "missing" in ex.check(root, generated)[1]


def test_check_is_exact(generated, tmp_path):
    """No solve runs in the export, so nothing in API.md may differ, tracker statistics
    of the worked example included (they come from the committed result)."""
    root = _copy_tree(tmp_path)
    doc = (root / ex.DOC_FILE).read_text()
    noisy = re.sub(r'"in_L_special": \d+', '"in_L_special": 1', doc)
    assert noisy != doc
    (root / ex.DOC_FILE).write_text(noisy)
    assert len(ex.check(root, generated)) == 1


def test_doc_follows_the_guide_and_the_examples(tmp_path):
    """API.md is GUIDE.md with its references filled in, the examples included."""
    root = _copy_tree(tmp_path)
    guide = (root / ex.GUIDE_FILE).read_text()
    (root / ex.GUIDE_FILE).write_text(guide.replace("Optional bearer API keys.",
                                                    "Optional bearer API keys (edited)."))
    result = json.loads((root / ex.RESULT_FILE).read_text())
    result["n_real"] = 17
    (root / ex.RESULT_FILE).write_text(json.dumps(result))
    doc = ex.generate(root)[ex.DOC_FILE]
    assert "Optional bearer API keys (edited)." in doc and '"n_real": 17' in doc
    assert "<!-- reference:" not in doc
    (root / ex.GUIDE_FILE).write_text(guide + "\n<!-- reference: nothing -->\n")
    with pytest.raises(ValueError, match="unknown reference 'nothing'"):
        ex.generate(root)


def test_worked_example_comparison_tolerates_only_tracker_noise():
    """The committed worked example against a fresh solve (tests/svc/test_worker.py and
    `python -m worker.example --check`): path-tracking statistics may differ between
    CPUs; certified counts may not."""
    committed = json.loads((ROOT / ex.RESULT_FILE).read_text())
    noisy = json.loads(json.dumps(committed))
    noisy["stages"]["in_L_special"] = 1
    noisy["stats"]["path_status"]["success"] = 1
    noisy["stats"]["seconds"] = 9.5
    noisy["solutions"][0]["residual"] = 1e-14
    assert noisy != committed
    assert worked.comparable(noisy) == worked.comparable(committed)
    noisy["stages"]["tight"] = 159
    assert worked.comparable(noisy) != worked.comparable(committed)


def test_error_examples_are_what_the_app_answers():
    """Each committed error body of API.md is the app's answer to its request."""
    from fastapi.testclient import TestClient

    cases = json.loads((ROOT / ex.ERRORS_FILE).read_text())
    assert [c["status"] for c in cases] == [422, 422, 401]
    for c in cases:
        req = dict(c["request"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            client = TestClient(ex.build_app(**c["settings"]))
        r = client.request(req.pop("method"), req.pop("path"),
                           headers={"content-type": "application/json"}, **req)
        got = {"status": r.status_code,
               "headers": {k: r.headers[k] for k in c["headers"]}, "body": r.json()}
        want = {k: c[k] for k in ("status", "headers", "body")}
        assert got == want, (f"{ex.ERRORS_FILE}: {c['what']}: the app now answers "
                             f"{json.dumps(got)}")


def test_the_export_imports_no_solver():
    """The service knows nothing of numba: importing every module of it and generating
    both files loads no solver module."""
    code = """if True:
        import importlib, pkgutil, sys
        import service
        from service import openapi_export
        for m in pkgutil.walk_packages(service.__path__, "service."):
            importlib.import_module(m.name)
        openapi_export.generate()
        solver = ("numba", "solver_core.solve", "solver_core.tracker",
                  "solver_core.witness_set", "solver_core.start_systems")
        print(sorted(m for m in sys.modules if m.startswith(solver)))
    """
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout


def test_cli_check_exit_status(monkeypatch, capsys, generated, tmp_path):
    monkeypatch.setattr(ex, "generate", lambda root=ROOT: generated)
    root = _copy_tree(tmp_path)
    assert ex.main(["--check", "--root", str(root)]) == 0
    (root / ex.DOC_FILE).write_text("hand-written\n")
    assert ex.main(["--check", "--root", str(root)]) == 1
    assert str(ex.DOC_FILE) in capsys.readouterr().err


# -- (b) every route, its operation id and its problem responses


def test_every_route_is_in_the_spec_with_its_operation_id(app, spec):
    seen = []
    for path, r in _routes(app):
        assert r.operation_id, f"{path}: no operation_id"
        for m in r.methods:
            op = spec["paths"].get(path, {}).get(m.lower())
            assert op is not None, f"{m} {path} is not in {ex.SPEC_FILE}"
            assert op["operationId"] == r.operation_id
            assert op.get("summary") and op.get("description"), f"{r.operation_id}"
            seen.append(r.operation_id)
    assert len(seen) == len(set(seen)), "duplicate operation ids"
    assert sorted(seen) == sorted(op["operationId"] for _, _, op in _ops(spec)), \
        "the spec lists operations the app does not serve"


def test_declared_problem_responses_are_documented(app, spec):
    for path, r in _routes(app):
        declared = sorted(int(c) for c in r.responses if 400 <= int(c) < 500)
        for m in r.methods:
            op = spec["paths"][path][m.lower()]
            for code in declared:
                resp = op["responses"].get(str(code))
                assert resp is not None, f"{r.operation_id}: {code} not documented"
                content = resp.get("content", {})
                assert PROBLEM_JSON in content, f"{r.operation_id} {code}: no {PROBLEM_JSON}"
                refs = [c.get("schema", {}).get("$ref") for c in content.values()]
                assert PROBLEM_REF in refs, f"{r.operation_id} {code}: no ProblemDetails"


def test_authenticated_operations_document_401(spec):
    for method, path, op in _ops(spec):
        if op.get("security"):
            assert "401" in op["responses"], f"{method.upper()} {path}"


def test_no_operation_documents_fastapis_validation_error(spec):
    bad = [f"{m.upper()} {p} {code}" for m, p, op in _ops(spec)
           for code, resp in op["responses"].items()
           if "HTTPValidationError" in json.dumps(resp)]
    assert bad == []


def test_problem_json_content_has_the_schema(spec):
    for method, path, op in _ops(spec):
        for code, resp in op["responses"].items():
            c = resp.get("content", {}).get(PROBLEM_JSON)
            if c is not None:
                assert c.get("schema", {}).get("$ref") == PROBLEM_REF, \
                    f"{method.upper()} {path} {code}"


# -- (c) API.md


def test_api_md_mentions_every_path_operation_and_schema(spec, doc):
    for method, path, op in _ops(spec):
        assert f"### {method.upper()} {path}" in doc
        assert f"`{op['operationId']}`" in doc
        assert f"`{path}`" in doc
        for code in op["responses"]:
            assert f"`{code}`" in doc
    names = spec["components"]["schemas"]
    assert names
    for name in names:
        assert f"### {name}" in doc, f"schema {name} not in {ex.DOC_FILE}"


def test_api_md_states_the_conventions(doc):
    for needed in ("RFC 9457", PROBLEM_JSON, "`errors`", "{loc, msg}", "TRIFOCAL_API_KEYS",
                   "Authorization: Bearer", "curl -s", "POST /v1/jobs", "GET /v1/jobs/",
                   "illustrative"):
        assert needed in doc, needed


def _example_bodies(doc):
    """(202 body, finished body) of the worked example."""
    tail = doc.split("## Worked example", 1)[1]
    blocks = re.findall(r"```json\n(.*?)\n```", tail, re.S)
    return json.loads(blocks[1]), json.loads(blocks[2])


def test_worked_example_is_valid_against_the_schema(doc, example5):
    payload = json.loads(doc.split("## Worked example", 1)[1].split("```json\n")[1]
                         .split("\n```")[0])
    assert payload == example5
    queued, finished = _example_bodies(doc)
    assert JobPublic.model_validate(queued).status == "queued"
    job = JobPublic.model_validate(finished)
    assert job.status == "finished" and job.id == queued["id"]
    res = job.result
    assert res["problem"] == "1PPP+4PPL" and res["status"] == "complete"
    assert (res["degree"], res["n_solutions"], res["n_real"]) == (160, 160, 18)
    sols = res["solutions"]
    assert [s["real"] for s in sols if isinstance(s, dict)] == [True, False]
    assert "17 more real" in sols[1] and "141 more complex" in sols[3]
