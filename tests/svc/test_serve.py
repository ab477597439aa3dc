"""`trifocal serve` as a user runs it: embedded Redis (no REDIS_URL), supervised
workers, a clean SIGTERM, and a restart that keeps every job (append-only file)."""

import json
import os
import signal
import subprocess
import sys
import time
from datetime import datetime

import httpx
import pytest

from tests.svc.stack import ROOT, children, free_port, instance

pytestmark = pytest.mark.integration


def _env(data_dir):
    env = {k: v for k, v in os.environ.items()
           if k not in ("REDIS_URL",) and not k.startswith("TRIFOCAL_")}
    env["TRIFOCAL_DATA_DIR"] = str(data_dir)
    return env


def _serve(data_dir, port, workers=1, log=None, env=None):
    out = open(log, "ab") if log else subprocess.DEVNULL
    p = subprocess.Popen([sys.executable, "-m", "solver_core.cli", "serve", "--port", str(port),
                          "--workers", str(workers)], cwd=ROOT,
                         env={**_env(data_dir), **(env or {})},
                         stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    end = time.monotonic() + 120
    while time.monotonic() < end:
        try:
            r = httpx.get(url + "/readyz", timeout=2)
            if r.status_code == 200 and r.json()["workers"] == workers:
                return p, url
        except httpx.HTTPError:
            pass
        assert p.poll() is None, "trifocal serve exited"
        time.sleep(0.2)
    p.kill()
    raise AssertionError("not ready")


def _term(p):
    kids = children(p.pid)
    p.send_signal(signal.SIGTERM)
    p.wait(60)
    time.sleep(0.5)
    alive = [k for k in kids if os.path.exists(f"/proc/{k}") and
             "zombie" not in open(f"/proc/{k}/status").read().lower()]
    return kids, alive


def test_serve_embedded_redis_restart_keeps_jobs(tmp_path, rng):
    payload, _ = instance(rng)
    port = free_port()
    p, url = _serve(tmp_path, port)
    try:
        r = httpx.post(url + "/v1/solve", json=payload, params={"wait_s": 60}, timeout=90)
        assert r.status_code == 200, r.text
        job = r.json()
        assert job["status"] == "finished" and job["result"]["n_solutions"] == 160
        # a worker killed by a user is respawned by the supervisor
        [worker] = [k for k in children(p.pid)
                    if b"worker" in open(f"/proc/{k}/cmdline", "rb").read()]
        os.kill(worker, signal.SIGKILL)
        end = time.monotonic() + 60
        while time.monotonic() < end:
            new = [k for k in children(p.pid) if k != worker and
                   b"worker" in open(f"/proc/{k}/cmdline", "rb").read()]
            if new:
                break
            time.sleep(0.2)
        assert new, "worker not respawned"
    finally:
        kids, alive = _term(p)
    assert p.returncode is not None and not alive, (kids, alive)
    assert (tmp_path / "appendonly.aof").exists() or (tmp_path / "appendonlydir").exists()

    p, url = _serve(tmp_path, free_port())
    try:
        again = httpx.get(url + f"/v1/jobs/{job['id']}", timeout=10).json()
        assert again["status"] == "finished"
        assert again["result"]["solutions"] == job["result"]["solutions"]
        # identical payload after the restart: the stored job, not a new solve
        d = httpx.post(url + "/v1/jobs", json=payload, timeout=10)
        assert d.status_code == 200 and d.json()["id"] == job["id"]
    finally:
        _term(p)


def test_serve_refuses_a_public_address_without_api_keys(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("TRIFOCAL_")}
    env["TRIFOCAL_DATA_DIR"] = str(tmp_path)
    r = subprocess.run([sys.executable, "-m", "solver_core.cli", "serve", "--host", "0.0.0.0"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "TRIFOCAL_API_KEYS" in r.stderr
    assert not (tmp_path / "redis.sock").exists()  # refused before starting anything


def test_one_serve_per_data_directory(tmp_path, rng):
    """A second instance on a held directory exits at once naming the first, which keeps
    serving; once the first is killed (-9), its lock is taken over and its jobs kept."""
    payload, _ = instance(rng)
    port = free_port()
    p, url = _serve(tmp_path, port)
    kids = children(p.pid)
    try:
        r = httpx.post(url + "/v1/solve", json=payload, params={"wait_s": 60}, timeout=90)
        assert r.status_code == 200, r.text
        job = r.json()
        t0 = time.monotonic()
        second = subprocess.run(
            [sys.executable, "-m", "solver_core.cli", "serve", "--port", str(free_port()),
             "--workers", "1"], cwd=ROOT, env=_env(tmp_path), stdin=subprocess.DEVNULL,
            capture_output=True, text=True, timeout=60)
        assert time.monotonic() - t0 < 15  # no Redis, no workers: it exits at once
        assert second.returncode == 1, second
        assert str(tmp_path) in second.stderr
        assert f"pid {p.pid}" in second.stderr and f"port {port}" in second.stderr
        # the first instance is untouched: its socket, its Redis, its workers
        assert (tmp_path / "redis.sock").exists()
        assert httpx.get(url + "/readyz", timeout=5).status_code == 200
        assert httpx.get(url + f"/v1/jobs/{job['id']}", timeout=5).json()["status"] == "finished"
        # its embedded Redis gone (the lock file names it): health says so
        owner = json.loads((tmp_path / "serve.lock").read_text())
        assert owner["pid"] == p.pid and owner["port"] == port and owner["redis_pid"] in kids
        os.kill(owner["redis_pid"], signal.SIGTERM)  # a clean exit: the AOF is flushed
        end = time.monotonic() + 20
        while os.path.exists(f"/proc/{owner['redis_pid']}/cmdline") and \
                b"redis" in open(f"/proc/{owner['redis_pid']}/cmdline", "rb").read():
            assert time.monotonic() < end, "redis-server did not exit"
            time.sleep(0.1)
        for path in ("/healthz", "/readyz"):
            r = httpx.get(url + path, timeout=30)
            assert r.status_code == 503 and "embedded Redis" in r.json()["detail"], r.text
    finally:
        p.send_signal(signal.SIGKILL)  # no cleanup: the lock is left to the kernel
        p.wait(10)
        for k in kids:  # the orphaned worker (the Redis goes by itself: PDEATHSIG)
            try:
                if b"worker" in open(f"/proc/{k}/cmdline", "rb").read():
                    os.kill(k, signal.SIGKILL)
            except (OSError, ProcessLookupError):
                pass
    p, url = _serve(tmp_path, free_port())
    try:
        again = httpx.get(url + f"/v1/jobs/{job['id']}", timeout=10).json()
        assert again["status"] == "finished"
        assert again["result"]["solutions"] == job["result"]["solutions"]
    finally:
        _term(p)


def _workers(p):
    return [k for k in children(p.pid) if b"worker" in open(f"/proc/{k}/cmdline", "rb").read()]


def _alive(pid):
    try:
        return "zombie" not in open(f"/proc/{pid}/status").read().lower()
    except OSError:
        return False


def _at(stamp):
    return datetime.fromisoformat(stamp.replace("Z", "+00:00"))


def _job_worker(data_dir, job_id, deadline):
    """The pid of the rq worker whose current job is job_id, from rq's worker registry
    on the embedded Redis (not by CPU use: an idle worker may be busy warming up)."""
    from redis import Redis
    from rq import Worker

    conn = Redis(unix_socket_path=str(data_dir / "redis.sock"))
    try:
        while True:
            for w in Worker.all(connection=conn):
                if w.get_current_job_id() == job_id and w.pid:
                    return w.pid
            assert time.monotonic() < deadline, "no worker holds the job"
            time.sleep(0.05)
    finally:
        conn.close()


@pytest.mark.faults
@pytest.mark.parametrize("workers,mode", [(1, None), (2, None), (2, "fork")])
def test_serve_requeues_a_killed_workers_job_at_once(tmp_path, example5, workers, mode):
    """kill -9 of a worker (and its horse in fork mode) mid-solve under trifocal serve
    (its default worker mode, simple, and fork): the supervisor reaps the worker and
    retries its job at once (not after rq's heartbeat TTL, ~80 s), so it finishes
    within 15 s + its solve time of the kill. With one worker the rerun waits for the
    new worker's start; with two the idle one takes it."""
    log = tmp_path / "serve.log"
    p, url = _serve(tmp_path / "data", free_port(), workers=workers, log=log,
                    env={"TRIFOCAL_WORKER_MODE": mode} if mode else None)
    try:
        with httpx.Client(base_url=url, timeout=30) as c:
            payload = dict(example5, options={"method": "witness", "seed": 31 + workers})
            job = c.post("/v1/jobs", json=payload).json()
            end = time.monotonic() + 120
            while (first := c.get(f"/v1/jobs/{job['id']}", params={"result": False})
                   .json())["status"] != "running":
                assert time.monotonic() < end, "never ran"
                time.sleep(0.05)
            busy, horses = [], []
            if mode == "fork":
                while not horses:  # the worker whose horse runs the job
                    assert time.monotonic() < end, "no work horse"
                    busy = [w for w in _workers(p) if children(w)]
                    horses = children(busy[0]) if busy else []
                    time.sleep(0.05)
                time.sleep(0.5)  # mid-solve (the witness method takes seconds here)
            else:  # the job runs in the worker itself
                busy = [_job_worker(tmp_path / "data", job["id"], end)]
                assert busy[0] in _workers(p), (busy, _workers(p))
                assert not children(busy[0]), "simple mode forked a horse"
                time.sleep(0.2)
            t_kill = time.monotonic()
            for pid in (busy[0], *horses):
                os.kill(pid, signal.SIGKILL)
            requeued = None
            while True:
                j = c.get(f"/v1/jobs/{job['id']}", params={"result": False}).json()
                if requeued is None and (j["status"] != "running"
                                         or j["started_at"] != first["started_at"]):
                    requeued = time.monotonic() - t_kill  # queued again, or rerunning
                if j["status"] in ("finished", "failed", "cancelled"):
                    break
                assert time.monotonic() - t_kill < 120, j
                time.sleep(0.1)
            after = time.monotonic() - t_kill
            assert j["status"] == "finished", j
            assert j["attempts"] == 2 and j["retries_left"] == 1, j
            solve_s = (_at(j["ended_at"]) - _at(j["started_at"])).total_seconds()
            print(f"{workers} worker(s): requeued {requeued:.2f} s after the kill, finished "
                  f"{after:.1f} s after it, its rerun {solve_s:.1f} s")
            assert requeued < 2, requeued
            assert after <= 15 + solve_s, (after, solve_s)
            assert not any(_alive(h) for h in horses)
            # the dead worker is not counted; its replacement is
            end = time.monotonic() + 60
            while c.get("/readyz").json().get("workers") != workers:
                assert time.monotonic() < end, c.get("/readyz").text
                time.sleep(0.2)
            assert busy[0] not in _workers(p)
    finally:
        _term(p)
    text = log.read_text()
    assert f"job {job['id']} of dead worker" in text and "requeued, 1 retries left" in text


@pytest.mark.faults
def test_a_chunked_batch_survives_the_kill_of_its_worker(tmp_path):
    """kill -9 of the worker running a chunk of anchor-method items under trifocal
    serve: the chunk is retried at once and resumes; every item ends finished, none
    lost, the items the dead worker had finished are not solved again (attempts 1),
    and at most the window it had started is rerun (attempts 2)."""
    from tests.svc.test_chunks import anchor_payloads
    from worker.chunk_tasks import WINDOW_MAX

    items = anchor_payloads(1200, seed=41)
    p, url = _serve(tmp_path / "data", free_port(), workers=1, log=tmp_path / "serve.log",
                    env={"TRIFOCAL_BATCH_CHUNK_ITEMS": "600"})
    try:
        with httpx.Client(base_url=url, timeout=60) as c:
            b = c.post("/v1/batches", json={"items": items}).json()
            end = time.monotonic() + 120
            while (counts := c.get(f"/v1/batches/{b['id']}").json()["counts"])[
                    "finished"] < 100:
                assert time.monotonic() < end, counts
                time.sleep(0.05)
            (worker,) = _workers(p)
            os.kill(worker, signal.SIGKILL)
            done_before = counts["finished"]
            end = time.monotonic() + 180
            while (counts := c.get(f"/v1/batches/{b['id']}").json()["counts"])[
                    "finished"] < len(items):
                assert time.monotonic() < end, counts
                assert counts["failed"] == counts["cancelled"] == counts["expired"] == 0
                time.sleep(0.2)
            attempts = []
            cursor = 0
            while cursor is not None:
                page = c.get(f"/v1/batches/{b['id']}/results",
                             params={"cursor": cursor, "limit": 200}).json()
                for it in page["items"]:
                    assert it["status"] == "finished" and it["result"] is not None, it
                    attempts.append(c.get(f"/v1/jobs/{it['job_id']}",
                                          params={"result": False}).json()["attempts"])
                cursor = page["next_cursor"] and int(page["next_cursor"])
            assert len(attempts) == len(items)
            assert attempts.count(1) >= done_before  # finished before the kill: kept
            # the window it had started is rerun (none, if the kill fell between two
            # windows: test_chunks.test_a_retried_chunk_resumes covers that rerun)
            assert attempts.count(2) <= WINDOW_MAX
            assert set(attempts) <= {1, 2}
    finally:
        _term(p)
