"""Real worker processes (`python -m worker`) against a real Redis: the end-to-end path,
and jobs that survive the death of their work horse or of the whole worker."""

import json
import os
import re
import signal
import subprocess
import time

import pytest

from service.openapi_export import RESULT_FILE
from tests.svc.conftest import ROOT, worker_process
from worker import example as worked

pytestmark = pytest.mark.integration


def _wait(client, job_id, until, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        j = client.get(f"/v1/jobs/{job_id}", params={"result": False}).json()
        if until(j):
            return j
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} still {j['status']} after {timeout_s} s")


def _children(pid):
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.fixture
def live_worker(settings):
    procs = []

    def start(log=None):
        out = open(log, "wb") if log else subprocess.DEVNULL
        p = worker_process(stdout=out, stderr=subprocess.STDOUT if log else out)
        procs.append(p)
        return p

    yield start
    for p in procs:
        _stop(p)


def test_end_to_end_example5(client, live_worker, example5, tmp_path):
    """POST Example 5, poll, 160 solutions (18 real) from a live worker process: the
    worked example of openapi/API.md (its committed result, tracker noise aside). Its
    log says when it loads, warms up and listens, and how long that took."""
    w = live_worker(tmp_path / "worker.log")
    job = client.post("/v1/jobs", json=example5).json()
    done = _wait(client, job["id"], lambda j: j["status"] in ("finished", "failed"), 120)
    assert done["status"] == "finished", done
    res = client.get(f"/v1/jobs/{job['id']}").json()["result"]
    assert res["n_solutions"] == 160 and res["n_real"] == 18 and res["status"] == "complete"
    committed = json.loads((ROOT / RESULT_FILE).read_text())
    assert worked.comparable(worked.shown_result(res)) == worked.comparable(committed), \
        f"{RESULT_FILE} is not what the worker returns: run `python -m worker.example`"
    assert client.get("/readyz").status_code == 200
    assert w.poll() is None
    log = (tmp_path / "worker.log").read_text()
    for line in (r"loading the witness set and \d+ start systems", r"loaded in [\d.]+ s",
                 r"warm in [\d.]+ s \(load [\d.]+ s, first solve [\d.]+ s\)",
                 rf"worker pid {w.pid} listening on queue"):
        assert re.search(line, log), (line, log)


def test_killed_work_horse_is_retried(client, live_worker, example5):
    """kill -9 of the job's process mid-solve: the worker sees it die and reruns it."""
    w = live_worker()
    payload = dict(example5, options={"method": "witness", "seed": 11})
    job = client.post("/v1/jobs", json=payload).json()
    _wait(client, job["id"], lambda j: j["status"] == "running", 120)
    horses = []
    end = time.monotonic() + 10
    while not horses and time.monotonic() < end:
        horses = _children(w.pid)
        time.sleep(0.05)
    assert horses, "no work horse"
    t0 = time.monotonic()
    for h in horses:
        os.kill(h, signal.SIGKILL)
    done = _wait(client, job["id"], lambda j: j["status"] in ("finished", "failed"), 120)
    assert done["status"] == "finished", done
    assert done["attempts"] == 2 and done["retries_left"] == 1
    assert time.monotonic() - t0 < 60
    assert w.poll() is None  # the worker itself survived


@pytest.mark.parametrize("mode", ["fork", "simple"])
def test_cancel_stops_a_running_solve(client, live_worker, example5, monkeypatch, mode):
    """DELETE of a running job: its horse is stopped (fork), or the solve stops at its
    next progress step (simple: no horse); the job ends cancelled with its end time and
    final stage, and the worker solves on."""
    monkeypatch.setenv("TRIFOCAL_WORKER_MODE", mode)
    w = live_worker()
    payload = dict(example5, options={"method": "witness", "seed": 13})
    job = client.post("/v1/jobs", json=payload).json()
    _wait(client, job["id"], lambda j: j["status"] == "running", 120)
    r = client.delete(f"/v1/jobs/{job['id']}")
    assert r.status_code == 200, r.text
    t_delete = time.monotonic()
    done = _wait(client, job["id"], lambda j: j["status"] != "running", 30)
    assert done["status"] == "cancelled", done
    assert time.monotonic() - t_delete < 10  # not the whole solve (tens of seconds)
    assert done["ended_at"] and done["ended_at"] >= done["started_at"], done
    assert done["progress"]["stage"] == "cancelled", done
    nxt = client.post("/v1/jobs", json=example5).json()
    assert _wait(client, nxt["id"], lambda j: j["status"] in ("finished", "failed"),
                 120)["status"] == "finished"
    assert w.poll() is None


@pytest.mark.faults
def test_killed_worker_job_runs_on_another(client, live_worker, example5, settings):
    """kill -9 of a worker and its horse: the job stays 'running' until its heartbeat
    expires (monitoring interval + 60 s), then a live worker's maintenance retries it."""
    a = live_worker()
    payload = dict(example5, options={"method": "witness", "seed": 12})
    job = client.post("/v1/jobs", json=payload).json()
    _wait(client, job["id"], lambda j: j["status"] == "running", 120)
    b = live_worker()  # idle: it will pick the job up again
    time.sleep(1.0)
    t0 = time.monotonic()
    for pid in [a.pid, *_children(a.pid)]:
        os.kill(pid, signal.SIGKILL)
    done = _wait(client, job["id"], lambda j: j["status"] in ("finished", "failed"), 180)
    recovery = time.monotonic() - t0
    assert done["status"] == "finished", done
    assert done["attempts"] == 2
    assert recovery < 120, recovery
    assert b.poll() is None
    print(f"recovered in {recovery:.1f} s")
