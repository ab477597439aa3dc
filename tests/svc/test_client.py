"""The Python client (solver_core.client) and the CLI's submit/wait against a live stack
(redis-server, uvicorn, a real worker): Example 5 through every call, the typed errors
with their problem+json bodies, batches in input order across pages, cancel, timeouts.

The estimation call is checked against a transport that answers as the pinned
/v1/estimations interface does (202 + Location, then a job-like resource), and on the
live stack.
"""

import asyncio
import json

import httpx
import pytest

from solver_core import cli
from solver_core import client as tc
from tests.svc.stack import ROOT, Stack, free_port

EX5 = {"n_solutions": 160, "n_real": 18}


def counts(result):
    return {"n_solutions": result["n_solutions"], "n_real": result["n_real"]}


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with Stack(tmp_path_factory.mktemp("client-stack"), workers=1) as s:
        yield s


@pytest.fixture(scope="module")
def solved(stack, example5):
    """Example 5 submitted and waited for once (the later calls deduplicate onto it)."""
    with tc.Client(stack.url) as c:
        job = c.submit(example5)
        done = c.wait(job, timeout=120, progress=True)
    return job, done


@pytest.mark.integration
def test_submit_and_wait_solve_example5(solved):
    job, done = solved
    assert job["status"] in ("queued", "running", "finished") and len(job["id"]) == 32
    assert done["status"] == "finished" and done["id"] == job["id"]
    assert counts(done["result"]) == EX5
    assert sum(s["real"] for s in done["result"]["solutions"]) == 18


@pytest.mark.integration
def test_solve_and_solutions_pages(stack, solved, example5):
    job, _ = solved
    with tc.Client(stack.url) as c:
        res = c.solve(example5, wait_s=30)
        assert counts(res) == EX5 and len(res["solutions"]) == 160
        real = c.solve(example5, real_only=True)
        assert counts(real) == EX5 and len(real["solutions"]) == 18
        sols = list(c.solutions(job, page_size=7))  # 23 pages
        assert len(sols) == 160 and [s["real"] for s in sols[:18]] == [True] * 18
        assert sols == res["solutions"]
        assert len(list(c.solutions(job, real_only=True, page_size=5))) == 18


@pytest.mark.integration
def test_batch_results_in_input_order_across_pages(stack, solved, example5):
    optimal = {**example5, "options": {"method": "optimal"}}
    with tc.Client(stack.url) as c:
        b = c.batch([example5, optimal, example5])
        assert b["size"] == 3 and b["job_ids"][0] == b["job_ids"][2] == solved[0]["id"]
        items = list(c.batch_results(b, page_size=1, timeout=120))
        assert [it["index"] for it in items] == [0, 1, 2]
        assert [it["job_id"] for it in items] == b["job_ids"]
        assert all(it["status"] == "finished" and counts(it["result"]) == EX5 for it in items)
        assert items[1]["result"]["stats"]["method"] == "optimal"
        assert c.get_batch(b)["counts"]["finished"] == 3


@pytest.mark.integration
def test_typed_errors_carry_the_problem(stack, solved, example5):
    with tc.Client(stack.url) as c:
        bad = {**example5, "correspondences": example5["correspondences"][:2]}
        with pytest.raises(tc.InvalidInput) as e:
            c.submit(bad)
        assert e.value.status == 422 and e.value.problem["status"] == 422
        assert e.value.errors and all({"loc", "msg"} <= set(x) for x in e.value.errors)
        with pytest.raises(tc.NotFound) as e:
            c.get("0" * 32)
        assert e.value.problem["title"] == "Not found" and "0000" in e.value.detail
        with pytest.raises(tc.Conflict):
            c.cancel(solved[0]["id"])  # it has finished
        with pytest.raises(TypeError, match="unknown option"):
            c.submit(example5, mehtod="witness")


@pytest.mark.integration
def test_cancel_and_timeout(stack, example5):
    with tc.Client(stack.url) as c:
        first = c.submit(example5, seed=11)   # the worker is busy with it for seconds
        second = c.submit(example5, seed=12)  # queued behind it
        with pytest.raises(tc.WaitTimeout) as e:
            c.wait(first, timeout=0.2)
        assert e.value.job["status"] in ("queued", "running")
        assert c.cancel(second)["status"] == "cancelled"
        with pytest.raises(tc.JobFailed) as e:
            c.wait(second, timeout=30)
        assert e.value.status == "cancelled"
        try:
            c.cancel(first)  # free the worker for the other tests
        except tc.Conflict:
            pass  # it had finished


@pytest.mark.integration
def test_async_client(stack, solved, example5):
    async def run():
        async with tc.AsyncClient(stack.url) as c:
            res = await c.solve(example5)
            done = await c.wait(solved[0]["id"], timeout=30)
            b = await c.batch([example5, example5])
            items = [it async for it in c.batch_results(b, page_size=1, timeout=60)]
            sols = [s async for s in c.solutions(solved[0]["id"], page_size=50)]
            with pytest.raises(tc.NotFound):
                await c.cancel("f" * 32)
            return res, done, items, sols

    res, done, items, sols = asyncio.run(run())
    assert counts(res) == EX5 and counts(done["result"]) == EX5
    assert [it["index"] for it in items] == [0, 1]
    assert all(counts(it["result"]) == EX5 for it in items)
    assert len(sols) == 160


@pytest.mark.integration
def test_cli_submit_then_wait(stack, solved, capsys):
    path = str(ROOT / "examples" / "example5.json")
    assert cli.main(["submit", path, "--url", stack.url]) == 0
    job_id = capsys.readouterr().out.strip()
    assert job_id == solved[0]["id"]  # the same job: deduplicated
    assert cli.main(["wait", job_id, "--url", stack.url, "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "solutions  160 (18 real, 142 complex)" in out
    assert f"job        {job_id} finished" in out
    assert sum(1 for line in out.splitlines() if line[4:7] == "  B") == 18
    assert cli.main(["wait", job_id, "--url", stack.url, "--json", "--real-only"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert counts(res) == EX5 and len(res["solutions"]) == 18
    assert cli.main(["submit", path, "--url", stack.url, "--wait", "--json", "--quiet"]) == 0
    assert counts(json.loads(capsys.readouterr().out)) == EX5


@pytest.mark.integration
def test_cli_exit_codes_against_the_service(stack, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"correspondences": []}))
    assert cli.main(["submit", str(bad), "--url", stack.url]) == cli.EXIT_INPUT
    assert "422" in capsys.readouterr().err
    assert cli.main(["wait", "0" * 32, "--url", stack.url]) == cli.EXIT_SERVICE
    assert "404" in capsys.readouterr().err
    closed = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    assert cli.main(["wait", "0" * 32, "--url", closed]) == cli.EXIT_SERVICE
    assert "127.0.0.1" in capsys.readouterr().err


@pytest.mark.integration
def test_plot_png_of_the_18_real_configurations(stack, solved):
    from solver_core import plot
    from tests.unit.test_plot import decode

    job_id = solved[0]["id"]
    with tc.Client(stack.url) as c:
        img = decode(c.plot(job_id))
        assert img.shape == (4 * plot.PANEL_PX[1] + 40, 5 * plot.PANEL_PX[0], 3)  # 18 panels
        assert decode(c.plot(job_id, solution=2)).shape == (*plot.SINGLE_PX[::-1], 3)
        assert decode(c.plot(job_id, size=(640, 480))).shape == (480, 640, 3)
        r = c.http.get(f"/v1/jobs/{job_id}/plot.png", params={"width": 300})
        assert r.headers["content-type"] == "image/png"
        assert decode(r.content).shape == (4 * plot.PANEL_PX[1] + 40, 300, 3)
        with pytest.raises(tc.InvalidInput) as e:
            c.plot(job_id, solution=19)
        assert "18 real" in e.value.detail
        with pytest.raises(tc.NotFound):
            c.plot("0" * 32)


@pytest.mark.redis
def test_plot_png_is_501_without_matplotlib(client, monkeypatch):
    from solver_core import plot

    monkeypatch.setattr(plot, "available", lambda: False)
    r = client.get("/v1/jobs/" + "0" * 32 + "/plot.png")
    assert r.status_code == 501
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json()["status"] == 501 and "trifocal[plot]" in r.json()["detail"]


def readme_blocks(section="## First ten minutes"):
    """(language, code) of each fenced block in a README section, in order."""
    import re

    text = (ROOT / "README.md").read_text()
    body = text[text.index(section):]
    body = body[:body.index("\n## ", 1)]
    return re.findall(r"```(\w+)\n(.*?)```", body, re.S)


@pytest.mark.integration
def test_readme_first_ten_minutes_as_written(stack, solved, tmp_path):
    """The section's commands, run as a user would in a second terminal (the stack
    stands in for ./scripts/run): only the address, the venv's and the example's paths
    are rewritten, and --url is added to the CLI's service calls."""
    import os
    import re
    import shutil
    import subprocess
    import sys

    from tests.unit.test_plot import decode

    if shutil.which("curl") is None:
        pytest.skip("no curl on this machine")
    blocks = readme_blocks()
    assert [lang for lang, _ in blocks] == ["bash", "bash", "python", "bash", "bash"]
    host = stack.url.removeprefix("http://")
    venv = os.path.dirname(sys.executable) + "/"
    example = str(ROOT / "examples" / "example5.json")

    def rewrite(code):
        code = code.replace("http://127.0.0.1:8000", stack.url).replace("localhost:8000", host)
        code = code.replace(".venv/bin/", venv).replace("examples/example5.json", example)
        return re.sub(r"(trifocal (?:submit|wait) [^#\n]*?)(\s+#|$)",
                      rf"\1 --url {stack.url}\2", code, flags=re.M)

    # python: the client block
    out = subprocess.run([sys.executable, "-c", rewrite(blocks[2][1])], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["complete", "160", "18"]
    # bash: curl, CLI and picture blocks in one shell (ID carries over); each command
    # reports its status, and each cams.png is kept under a number
    script = ["set -o pipefail"]
    for k, (_, code) in enumerate(blocks[1:2] + blocks[3:]):
        for i, cmd in enumerate(re.split(r"(?<!\\)\n", rewrite(code).strip())):
            script += [cmd, f'rc=$?; echo; echo "@@ {k}.{i} $rc"',  # curl ends with no newline
                       f'[ -f cams.png ] && mv cams.png cams_{k}{i}.png; true']
    out = subprocess.run(["bash", "-c", "\n".join(script)], cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)
    codes = re.findall(r"^@@ (\S+) (\d+)$", out.stdout, re.M)
    assert len(codes) == 8 and all(c == "0" for _, c in codes), (codes, out.stderr[-2000:])
    assert "complete 160 18" in out.stdout  # the curl block's last line
    assert out.stdout.count("solutions  160 (18 real, 142 complex)") == 3  # submit, wait, solve
    pngs = sorted(tmp_path.glob("cams_*.png"))
    assert len(pngs) == 2  # the service's and trifocal plot's
    for png in pngs:
        assert decode(png.read_bytes()).shape == (4 * 380 + 40, 5 * 420, 3)  # 18 panels


# -- estimate: the pinned interface, answered by a transport

def estimation_transport(seen):
    """POST /v1/estimations → 202 + Location; GET it → queued, running, finished."""
    states = iter(["queued", "running", "finished"])
    result = {"cameras": [[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]] * 3,
              "inliers": {"points": [True, False], "lines": [True]}}

    def handler(request: httpx.Request):
        seen.append((request.method, request.url.path, dict(request.url.params),
                     json.loads(request.content) if request.content else None))
        if request.method == "POST" and request.url.path == "/v1/estimations":
            return httpx.Response(202, json={"id": "e1", "status": "queued"},
                                  headers={"Location": "/v1/estimations/e1"})
        if request.method == "GET" and request.url.path == "/v1/estimations/e1":
            if request.url.params.get("result") == "false":
                return httpx.Response(200, json={"id": "e1", "status": next(states),
                                                 "progress": {"stage": "ransac"}})
            return httpx.Response(200, json={"id": "e1", "status": "finished",
                                             "result": result})
        return httpx.Response(404, json={"type": "about:blank", "title": "Not found",
                                         "status": 404, "detail": "no such resource"},
                              headers={"content-type": "application/problem+json"})

    return handler, result


def test_estimate_follows_location_until_finished():
    seen = []
    handler, result = estimation_transport(seen)
    points = [{"views": [[0, 0], [1, 1], [2, 2]]}] * 2
    with tc.Client("http://test", transport=httpx.MockTransport(handler),
                   poll_interval=0.01) as c:
        out = c.estimate(points=points, lines=[{"views": [[1, 0, 0]] * 3}],
                         options={"threshold_px": 2})
    assert out == result
    method, path, _, body = seen[0]
    assert (method, path) == ("POST", "/v1/estimations")
    assert body == {"points": points, "lines": [{"views": [[1, 0, 0]] * 3}],
                    "options": {"threshold_px": 2}}  # intrinsics None: left out
    polls = [p for m, p, q, _ in seen[1:] if q.get("result") == "false"]
    assert polls == ["/v1/estimations/e1"] * 3  # queued, running, finished


def test_estimate_async_and_errors():
    seen = []
    handler, result = estimation_transport(seen)

    async def run():
        async with tc.AsyncClient("http://test", transport=httpx.MockTransport(handler),
                                  poll_interval=0.01) as c:
            out = await c.estimate(points=[], intrinsics=None)
            with pytest.raises(tc.NotFound) as e:
                await c.get("nope")
            return out, e.value

    out, err = asyncio.run(run())
    assert out == result
    assert err.status == 404 and err.problem["detail"] == "no such resource"


@pytest.mark.integration
def test_estimate_on_the_live_stack(stack):
    """Client.estimate against the service: examples/estimation.json's cameras."""
    import numpy as np

    from solver_core.scenes import pose_errors_deg, robust_instance

    inst = robust_instance("forward", 2026, 0, 200, 50, 1.0, 0.3, options={"seed": 1})
    req = json.loads((ROOT / "examples" / "estimation.json").read_text())
    with tc.Client(stack.url) as c:
        res = c.estimate(points=req["points"], lines=req["lines"],
                         intrinsics=req["intrinsics"], options=req["options"], timeout=300)
    assert res["status"] == "ok"
    assert pose_errors_deg(np.array(res["cameras"]), inst.scene)["max"] < 2.0
    assert len(res["inliers"]["lines"]) == 50
