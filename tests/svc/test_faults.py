"""Faults survived by a live stack (real redis-server, API and worker processes on
loopback). CI runs each once; scripts/reliability repeats each and reports."""

import signal
import time

import numpy as np
import pytest

from tests.svc.stack import Stack, instance, wait_terminal

pytestmark = [pytest.mark.integration, pytest.mark.faults]


def _batch(client, n, seed):
    rng = np.random.default_rng(seed)
    items = [instance(rng)[0] for _ in range(n)]
    r = client.post("/v1/batches", json={"items": items})
    assert r.status_code == 202, r.text
    return r.json()


def _wait_finished(client, ids, k, timeout_s=180):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        done = [j for j in ids if client.get(f"/v1/jobs/{j}", params={"result": False})
                .json()["status"] == "finished"]
        if len(done) >= k:
            return done
        time.sleep(0.2)
    raise AssertionError(f"fewer than {k} finished")


def redis_restart(stack: Stack, n=8, down_s=3.0, seed=0) -> dict:
    """kill -9 Redis mid-batch, answer 503 while it is down, restart it: nothing lost."""
    with stack.client() as c:
        b = _batch(c, n, seed)
        ids = b["job_ids"]
        early = _wait_finished(c, ids, 2)
        before = {j: c.get(f"/v1/jobs/{j}").json()["result"] for j in early}
        stack.stop_redis(signal.SIGKILL)
        down = [c.get(f"/v1/jobs/{ids[0]}"), c.post("/v1/jobs", json=instance(
            np.random.default_rng(seed + 99))[0]), c.get(f"/v1/batches/{b['id']}")]
        time.sleep(down_s)
        t0 = time.monotonic()
        stack.start_redis()
        jobs = wait_terminal(c, ids, timeout_s=300)
        after = {j: c.get(f"/v1/jobs/{j}").json()["result"] for j in early}
        counts = c.get(f"/v1/batches/{b['id']}").json()["counts"]
    return {"down_responses": [(r.status_code, r.headers.get("content-type", ""),
                                r.json().get("title")) for r in down],
            "terminal": len(jobs), "n": n, "statuses": sorted(j["status"] for j in jobs.values()),
            "finished_survived": before == after, "counts": counts,
            "resume_s": round(time.monotonic() - t0, 1),
            "attempts": sorted(j["attempts"] for j in jobs.values())}


def api_restart(stack: Stack, n=6, seed=1) -> dict:
    """kill -9 the API mid-batch and start it again: the batch completes."""
    with stack.client() as c:
        b = _batch(c, n, seed)
        _wait_finished(c, b["job_ids"], 1)
    stack.stop_api(signal.SIGKILL)
    time.sleep(1.0)
    stack.start_api()
    with stack.client() as c:
        jobs = wait_terminal(c, b["job_ids"], timeout_s=300)
        counts = c.get(f"/v1/batches/{b['id']}").json()["counts"]
    return {"terminal": len(jobs), "n": n, "counts": counts,
            "statuses": sorted(j["status"] for j in jobs.values())}


def time_limit(stack: Stack, seed=2) -> dict:
    """A job past its time limit fails with the reason; the worker then solves on."""
    rng = np.random.default_rng(seed)
    slow, _ = instance(rng, "11PLL")
    slow["options"] = {"method": "witness", "time_limit_s": 0.3}
    ok, _ = instance(rng)
    with stack.client() as c:
        a = c.post("/v1/jobs", json=slow).json()["id"]
        b = c.post("/v1/jobs", json=ok).json()["id"]
        jobs = wait_terminal(c, [a, b], timeout_s=120)
    return {"slow": (jobs[a]["status"], jobs[a]["error"]), "next": jobs[b]["status"],
            "workers_alive": all(w.poll() is None for w in stack.workers)}


def test_redis_restart_loses_nothing(tmp_path):
    with Stack(tmp_path, workers=1) as stack:
        out = redis_restart(stack)
    for status, ctype, _title in out["down_responses"]:
        assert status == 503 and ctype.startswith("application/problem+json"), out
    assert out["terminal"] == out["n"] and set(out["statuses"]) == {"finished"}, out
    assert out["finished_survived"], out


def test_api_restart_loses_nothing(tmp_path):
    with Stack(tmp_path, workers=1) as stack:
        out = api_restart(stack)
    assert out["terminal"] == out["n"] and set(out["statuses"]) == {"finished"}, out
    assert out["counts"]["finished"] == out["n"]


def test_time_limit_fails_and_worker_stays_healthy(tmp_path):
    with Stack(tmp_path, workers=1) as stack:
        out = time_limit(stack)
    assert out["slow"][0] == "failed" and out["slow"][1].startswith("time limit"), out
    assert out["next"] == "finished" and out["workers_alive"], out
