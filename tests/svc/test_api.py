"""API tests through httpx (TestClient) against the app and a real Redis; jobs run in
this process by rq's burst worker."""

import copy
import json
import time

import pytest

from tests.svc.conftest import burst

pytestmark = pytest.mark.redis

PROBLEM_JSON = "application/problem+json"


def _is_problem(r, status):
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM_JSON)
    body = r.json()
    assert body["status"] == status and body["title"]
    assert "Traceback" not in r.text and "/work/" not in r.text and "site-packages" not in r.text
    return body


def test_problems_lists_the_registry(client):
    ps = client.get("/v1/problems").json()
    assert len(ps) == 66
    by = {p["name"]: p for p in ps}
    assert by["1PPP+4PPL"] == {"name": "1PPP+4PPL", "counts": {"PPP": 1, "PPL": 4},
                               "degree": 160, "optimal": True, "auto_method": "elimination"}
    assert [p["name"] for p in ps if p["auto_method"] == "witness"] == [
        "1PPL+9PLL", "1LLL+9PLL", "11PLL"]  # the three above the crossover degree
    assert max(p["degree"] for p in ps) == 4912 and by["11PLL"]["degree"] == 4912
    assert sum(p["degree"] for p in ps) == 80728


def test_malformed_payload_names_the_element(client, example5):
    bad = copy.deepcopy(example5)
    bad["correspondences"][3]["views"][2] = [0, 0, 0]
    body = _is_problem(client.post("/v1/jobs", json=bad), 422)
    assert body["errors"] == [{"loc": "correspondences[3].views[2]",
                               "msg": "zero vector (a homogeneous vector must be nonzero)"}]
    bad["correspondences"][1]["views"][0] = ["1", 2]
    body = _is_problem(client.post("/v1/jobs", json=bad), 422)
    assert any(e["loc"] == "correspondences[1].views[0][0]" for e in body["errors"])


def test_non_minimal_mix_states_the_counts(client, example5):
    bad = copy.deepcopy(example5)
    del bad["correspondences"][4]
    body = _is_problem(client.post("/v1/jobs", json=bad), 422)
    assert body["errors"][0]["loc"] == "correspondences"
    assert "not minimal" in body["detail"] and "9" in body["detail"]


def test_invalid_json_and_nan(client):
    body = _is_problem(client.post("/v1/jobs", content=b'{"correspondences": [',
                                   headers={"content-type": "application/json"}), 422)
    assert body["errors"][0]["loc"] == "body" and "invalid JSON" in body["errors"][0]["msg"]
    text = '{"correspondences":[{"type":"PPP","views":[[1,2],[1,2],[NaN,1,1]]}]}'
    body = _is_problem(client.post("/v1/jobs", content=text,
                                   headers={"content-type": "application/json"}), 422)
    assert body["errors"][0]["loc"] == "correspondences[0].views[2][0]"


def test_unknown_job_and_bad_id_are_404(client):
    _is_problem(client.get("/v1/jobs/" + "0" * 32), 404)
    _is_problem(client.get("/v1/jobs/../../etc/passwd"), 404)
    _is_problem(client.get("/v1/batches/nothing"), 404)


def test_job_lifecycle_with_dedup_and_solutions_pages(client, settings, redis, example5):
    # the optimal method: the same 160 solutions as example5.json's witness, 10x faster
    example5 = dict(example5, options={"method": "optimal"})
    r = client.post("/v1/jobs", json=example5)
    assert r.status_code == 202
    job = r.json()
    assert r.headers["location"] == f"/v1/jobs/{job['id']}"
    assert job["status"] == "queued" and len(job["id"]) == 32
    assert job["problem"] == "1PPP+4PPL" and job["attempts"] == 0
    again = client.post("/v1/jobs", json=example5)
    assert again.status_code == 200 and again.json()["id"] == job["id"]
    assert again.json()["deduplicated"] is True
    seeded = copy.deepcopy(example5)
    seeded["options"]["seed"] = 7  # an explicit seed is another job
    assert client.post("/v1/jobs", json=seeded).json()["id"] != job["id"]
    client.delete(f"/v1/jobs/{client.post('/v1/jobs', json=seeded).json()['id']}")

    burst(settings, redis)
    done = client.get(f"/v1/jobs/{job['id']}").json()
    assert done["status"] == "finished", done
    assert done["attempts"] == 1 and done["ended_at"] and done["started_at"]
    res = done["result"]
    assert res["status"] == "complete" and res["n_solutions"] == 160 and res["n_real"] == 18
    assert len(res["solutions"]) == 160
    # real_only and pages
    real = client.get(f"/v1/jobs/{job['id']}?real_only=true").json()["result"]
    assert len(real["solutions"]) == 18 and all(s["real"] for s in real["solutions"])
    seen, cursor = [], 0
    while cursor is not None:
        page = client.get(f"/v1/jobs/{job['id']}/solutions",
                          params={"cursor": cursor, "limit": 50}).json()
        seen += page["solutions"]
        cursor = page["next_cursor"] and int(page["next_cursor"])
    assert seen == res["solutions"]
    # finished jobs are returned again, not re-solved; they cannot be cancelled
    assert client.post("/v1/jobs", json=example5).json()["id"] == job["id"]
    _is_problem(client.delete(f"/v1/jobs/{job['id']}"), 409)


def test_cancelled_job_is_replaced_on_resubmit(client, settings, redis, example5):
    job = client.post("/v1/jobs", json=example5).json()
    r = client.delete(f"/v1/jobs/{job['id']}")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    got = client.get(f"/v1/jobs/{job['id']}").json()
    assert got["status"] == "cancelled" and got["progress"] == {"stage": "cancelled"}
    assert got["ended_at"] and got["ended_at"] >= got["created_at"] and r.json()["ended_at"]
    again = client.delete(f"/v1/jobs/{job['id']}")  # a no-op: the end stays as it was
    assert again.status_code == 200 and again.json()["ended_at"] == got["ended_at"]
    new = client.post("/v1/jobs", json=example5).json()
    assert new["id"] != job["id"] and new["status"] == "queued"
    client.delete(f"/v1/jobs/{new['id']}")
    burst(settings, redis)
    assert client.get(f"/v1/jobs/{new['id']}").json()["status"] == "cancelled"


def _instance(rng, name="1PPP+4PPL"):
    from solver_core.geometry import synthetic_scene
    from solver_core.problems import REGISTRY

    p = REGISTRY[name]
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    return {"correspondences": [{"type": k, "views": [list(map(float, v)) for v in views]}
                                for k, views in corr]}, scene


def test_batch_counts_agree_with_each_jobs_status(client, settings, redis, rng):
    from rq.job import Job, JobStatus
    from rq.serializers import JSONSerializer

    items = [_instance(rng)[0] for _ in range(6)]
    batch = client.post("/v1/batches", json={"items": items}).json()
    ids = batch["job_ids"]
    jobs = [Job.fetch(i, connection=redis, serializer=JSONSerializer) for i in ids]
    jobs[0].set_status(JobStatus.FINISHED)  # a solve that hit its time limit
    jobs[0].meta["error"] = "time limit: 10 of 160 solutions found"
    jobs[0].save_meta()
    jobs[1].set_status(JobStatus.FINISHED)
    jobs[2].set_status(JobStatus.FAILED)
    jobs[3].set_status(JobStatus.STARTED)
    client.delete(f"/v1/jobs/{ids[4]}")
    redis.delete(Job.key_for(ids[5]))  # expired
    want = {"queued": 0, "running": 1, "finished": 1, "failed": 2, "cancelled": 1,
            "expired": 1}
    assert client.get(f"/v1/batches/{batch['id']}").json()["counts"] == want
    seen = [client.get(f"/v1/jobs/{i}") for i in ids]
    assert [r.json()["status"] if r.status_code == 200 else "expired" for r in seen] == [
        "failed", "finished", "failed", "running", "cancelled", "expired"]


def test_batch_counts_read_only_the_open_items_again(client, settings, redis, rng,
                                                     monkeypatch):
    """A poll reads again only the items that had not ended at the last one (final
    states are kept per batch for store.ENDED_CACHE_S); an item that expired after it
    ended shows as expired once that cache is renewed."""
    from rq.job import Job, JobStatus
    from rq.serializers import JSONSerializer

    import service.store as store_module

    items = [_instance(rng)[0] for _ in range(4)]
    batch = client.post("/v1/batches", json={"items": items}).json()
    ids = batch["job_ids"]
    jobs = [Job.fetch(i, connection=redis, serializer=JSONSerializer) for i in ids]
    jobs[0].set_status(JobStatus.FINISHED)
    jobs[1].set_status(JobStatus.FAILED)
    url = f"/v1/batches/{batch['id']}"
    assert client.get(url).json()["counts"] == {
        "queued": 2, "running": 0, "finished": 1, "failed": 1, "cancelled": 0, "expired": 0}
    store = client.app.state.store
    read = []
    rows = store._rows
    monkeypatch.setattr(store, "_rows", lambda part: read.extend(part) or rows(part))
    jobs[2].set_status(JobStatus.FINISHED)
    assert client.get(url).json()["counts"]["finished"] == 2
    assert sorted(read) == sorted(ids[2:])  # the two open ones, not the ended ones
    read.clear()
    redis.delete(Job.key_for(ids[0]))  # its hash expired after it ended
    counts = client.get(url).json()["counts"]
    assert read == [ids[3]] and counts["finished"] == 2 and counts["expired"] == 0
    monkeypatch.setattr(store_module, "ENDED_CACHE_S", 0.0)
    counts = client.get(url).json()["counts"]
    assert counts == {"queued": 1, "running": 0, "finished": 1, "failed": 1,
                      "cancelled": 0, "expired": 1}
    assert sorted(read[1:]) == sorted(ids)  # renewed: every item read again


def test_batch_in_input_order_with_duplicates(client, settings, redis, rng):
    a, sa = _instance(rng)
    b, sb = _instance(rng, "3PPP+1PPL")
    r = client.post("/v1/batches", json={"items": [a, b, a]})
    assert r.status_code == 202, r.text
    batch = r.json()
    ids = batch["job_ids"]
    assert len(ids) == 3 and ids[0] == ids[2] != ids[1]
    assert batch["size"] == 3 and batch["counts"]["queued"] == 3
    burst(settings, redis)
    st = client.get(f"/v1/batches/{batch['id']}").json()
    assert st["counts"]["finished"] == 3
    page1 = client.get(f"/v1/batches/{batch['id']}/results", params={"limit": 2}).json()
    assert [i["index"] for i in page1["items"]] == [0, 1] and page1["next_cursor"] == "2"
    page2 = client.get(f"/v1/batches/{batch['id']}/results",
                       params={"cursor": 2, "limit": 2}).json()
    assert page2["next_cursor"] is None
    items = page1["items"] + page2["items"]
    assert [i["job_id"] for i in items] == ids
    assert items[0]["result"]["problem"] == "1PPP+4PPL"
    assert items[1]["result"]["problem"] == "3PPP+1PPL"
    assert items[1]["result"]["n_solutions"] == 272
    # the true cameras are among the real answers of item 0
    import numpy as np
    truth = np.asarray(sa.B)
    best = min(np.linalg.norm(np.asarray(s["cameras"][1])[:, :3] - truth[:, :3])
               for s in items[0]["result"]["solutions"] if s["real"])
    assert best < 1e-6


def test_batch_validation_names_the_item(client, rng):
    a, _ = _instance(rng)
    bad = copy.deepcopy(a)
    bad["correspondences"][0]["type"] = "PPL"
    body = _is_problem(client.post("/v1/batches", json={"items": [a, bad]}), 422)
    assert body["errors"][0]["loc"] == "correspondences" or \
        body["errors"][0]["loc"].startswith("items[1]")


def test_batch_limit_and_queue_full(client, settings, rng, monkeypatch):
    a, _ = _instance(rng)
    settings.max_batch_items = 2
    body = _is_problem(client.post("/v1/batches", json={"items": [a, a, a]}), 422)
    assert "at most 2" in body["detail"]
    settings.max_queue = 1
    b, _ = _instance(rng)
    assert client.post("/v1/jobs", json=a).status_code == 202
    r = client.post("/v1/jobs", json=b)
    _is_problem(r, 429)
    assert r.headers["retry-after"]


def test_cancel_batch(client, settings, redis, rng):
    items = [_instance(rng)[0] for _ in range(3)]
    batch = client.post("/v1/batches", json={"items": items}).json()
    r = client.delete(f"/v1/batches/{batch['id']}")
    assert r.status_code == 200 and r.json()["counts"]["cancelled"] == 3


def test_body_size_limit(client, settings):
    settings.max_body_bytes = 2048
    body = _is_problem(client.post("/v1/jobs", content=b"x" * 5000,
                                   headers={"content-type": "application/json"}), 413)
    assert "2048" in body["detail"]


def test_api_keys_scope_jobs(client, settings, example5):
    settings.api_keys = "alpha,beta"
    _is_problem(client.post("/v1/jobs", json=example5), 401)
    _is_problem(client.post("/v1/jobs", json=example5,
                            headers={"Authorization": "Bearer wrong"}), 401)
    a = client.post("/v1/jobs", json=example5, headers={"Authorization": "Bearer alpha"})
    assert a.status_code == 202
    b = client.post("/v1/jobs", json=example5, headers={"Authorization": "Bearer beta"})
    assert b.status_code == 202 and b.json()["id"] != a.json()["id"]  # dedup is per key
    jid = a.json()["id"]
    _is_problem(client.get(f"/v1/jobs/{jid}", headers={"Authorization": "Bearer beta"}), 404)
    assert client.get(f"/v1/jobs/{jid}",
                      headers={"Authorization": "Bearer alpha"}).status_code == 200


def test_health_ready_metrics(client, settings, redis, rng):
    assert client.get("/healthz").json() == {"status": "ok"}
    _is_problem(client.get("/readyz"), 503)  # no worker on this test's queue
    client.post("/v1/jobs", json=_instance(rng)[0])
    burst(settings, redis)
    text = client.get("/metrics").text
    assert 'trifocal_jobs{status="finished"} 1' in text
    assert 'trifocal_jobs_completed_total{outcome="complete"} 1' in text
    assert "trifocal_solve_seconds_count 1" in text
    assert "trifocal_queue_length 0" in text


def test_solve_waits_or_answers_202(client, settings, redis, rng):
    a, _ = _instance(rng)
    r = client.post("/v1/solve", json=a, params={"wait_s": 0})
    assert r.status_code == 202 and r.json()["status"] == "queued"
    burst(settings, redis)
    r = client.post("/v1/solve", json=a, params={"wait_s": 1, "real_only": True})
    assert r.status_code == 200 and r.json()["status"] == "finished"
    res = r.json()["result"]
    assert res["n_solutions"] == 160 and all(s["real"] for s in res["solutions"])


def test_time_limit_fails_the_job_with_the_reason(client, settings, redis, rng):
    a, _ = _instance(rng, "11PLL")
    a["options"] = {"time_limit_s": 0.05, "method": "witness"}
    job = client.post("/v1/jobs", json=a).json()
    burst(settings, redis)
    j = client.get(f"/v1/jobs/{job['id']}").json()
    assert j["status"] == "failed" and j["error"].startswith("time limit")
    assert j["attempts"] == 1  # not retried: retries are for dead workers
    assert j["result"]["status"] == "time_limit"


def test_time_limit_above_server_maximum(client, settings, example5):
    settings.max_time_limit_s = 30
    bad = copy.deepcopy(example5)
    bad["options"]["time_limit_s"] = 31
    body = _is_problem(client.post("/v1/jobs", json=bad), 422)
    assert body["errors"][0]["loc"] == "options.time_limit_s"
    # the validator's message, as `trifocal solve` prints it
    assert body["errors"][0]["msg"] == "out of range: need 0 < time_limit_s <= 30"


@pytest.mark.parametrize("path", ["/v1/jobs", "/v1/solve", "/v1/batches"])
def test_wrong_method_and_media(client, path):
    r = client.put(path, json={})
    _is_problem(r, 405)
    assert r.headers["allow"] == "POST"
    r = client.post(path, content=json.dumps({"x": 1}), headers={"content-type": "text/plain"})
    body = _is_problem(r, 415)
    assert "Content-Type: text/plain" in body["detail"] and "application/json" in body["detail"]
    assert body["errors"][0]["loc"] == "header.content-type"


@pytest.mark.parametrize("ctype,status", [
    (None, 415), ("application/x-www-form-urlencoded", 415), ("multipart/form-data", 415),
    ("", 415), ("application/json; charset=utf-8", 422), ("application/problem+json", 422),
    ("APPLICATION/JSON", 422)])
def test_only_json_bodies(client, ctype, status):
    """A JSON type reaches the validator (422: the body is not a solve request); any
    other, or none, is a 415 that says which type it got."""
    headers = {} if ctype is None else {"content-type": ctype}
    body = _is_problem(client.post("/v1/jobs", content=b'{"x": 1}', headers=headers), status)
    if status == 415:
        shown = "none given" if ctype is None else (ctype or "an empty one")
        assert body["detail"].endswith(f"Content-Type: {shown}"), body


@pytest.mark.parametrize("path", ["/v1/jobs/" + "0" * 32, "/v1/batches/" + "0" * 32])
@pytest.mark.parametrize("method", ["OPTIONS", "PUT", "PATCH", "POST"])
def test_a_405_lists_every_method_of_the_resource(client, path, method):
    """Starlette named only the first route matching the path (Allow: GET, though the
    resource has DELETE too)."""
    r = client.request(method, path)
    _is_problem(r, 405)
    assert r.headers["allow"] == "GET, HEAD, DELETE"
    assert client.request("GET", path + "/results" if "batches" in path else
                          path + "/solutions").status_code == 404  # the rest still routes


def test_concurrent_identical_submissions_share_one_job(client, rng):
    from concurrent.futures import ThreadPoolExecutor

    a, _ = _instance(rng)
    with ThreadPoolExecutor(8) as pool:
        ids = list(pool.map(lambda _: client.post("/v1/jobs", json=a).json()["id"], range(16)))
    assert len(set(ids)) == 1


def test_simple_worker_mode_solves_without_forking(client, settings, redis, rng, monkeypatch):
    import worker.tasks
    from worker.main import build_worker

    calls = []
    real = worker.tasks.solve
    monkeypatch.setattr(worker.tasks, "solve", lambda *a, **k: calls.append(1) or real(*a, **k))
    a, _ = _instance(rng)
    b, _ = _instance(rng)
    client.post("/v1/jobs", json=a)
    burst(settings, redis)  # fork mode: the solve runs in a horse, invisible here
    assert calls == []
    settings.worker_mode = "simple"
    assert type(build_worker(redis, settings)).__name__ == "TrifocalSimpleWorker"
    job = client.post("/v1/jobs", json=b).json()
    burst(settings, redis)
    assert calls == [1]  # ran in this very process
    j = client.get(f"/v1/jobs/{job['id']}").json()
    assert j["status"] == "finished" and j["result"]["n_solutions"] == 160


def test_waiting_clients_hold_no_thread(client, rng):
    """POST /v1/solve waits on redis.asyncio: with a thread pool of 2, six clients that
    each wait 1 s for a queued job are all answered after about 1 s (waits that held a
    thread would take 3 s, two at a time)."""
    from concurrent.futures import ThreadPoolExecutor

    import anyio.to_thread

    def two_threads():
        anyio.to_thread.current_default_thread_limiter().total_tokens = 2

    client.portal.call(two_threads)  # in the app's event loop, whose limiter it is
    items = [_instance(rng)[0] for _ in range(6)]
    t0 = time.monotonic()
    with ThreadPoolExecutor(6) as pool:
        rs = list(pool.map(lambda p: client.post("/v1/solve", json=p, params={"wait_s": 1}),
                           items))
    elapsed = time.monotonic() - t0
    assert [r.status_code for r in rs] == [202] * 6, [r.text for r in rs]
    assert len({r.json()["id"] for r in rs}) == 6
    assert elapsed < 2.5, f"{elapsed:.2f} s: the waits held threads"


def _worker_log(tmp_path):
    """The worker log of burst()'s horses, in a file (they are forked: the test
    process's log capture does not see them)."""
    import logging

    path = tmp_path / "worker.log"
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
    logger = logging.getLogger("trifocal.worker")
    logger.addHandler(handler)
    return path, lambda: logger.removeHandler(handler)


def test_a_solver_exception_fails_the_job_saying_why(client, settings, redis, rng, tmp_path,
                                                     monkeypatch):
    """Type and message, no path, no retry (the same solve would fail again); the
    traceback is in the worker log."""
    import worker.tasks

    def broken(*a, **k):
        raise ValueError("cannot read /opt/trifocal/data/start_systems/x.npz: truncated")

    monkeypatch.setattr(worker.tasks, "solve", broken)
    job = client.post("/v1/jobs", json=_instance(rng)[0]).json()
    path, done = _worker_log(tmp_path)
    try:
        burst(settings, redis)
    finally:
        done()
    j = client.get(f"/v1/jobs/{job['id']}").json()
    assert j["status"] == "failed" and j["attempts"] == 1, j
    assert j["error"] == ("internal error in the solver: ValueError: cannot read <path>: "
                          "truncated"), j["error"]
    assert j["ended_at"] and j["progress"]["stage"] == "done"
    log = path.read_text()
    assert "Traceback" in log and "ValueError: cannot read /opt/trifocal" in log, log


def test_a_worker_death_says_how_and_counts_the_attempts(client, settings, redis, rng,
                                                         monkeypatch):
    """Each attempt's horse is killed (-9) mid-solve: retried, then failed saying so,
    with every attempt counted (the message said 'attempts: 0, no retries left')."""
    import os
    import signal

    import worker.tasks

    settings.retries = 1
    monkeypatch.setattr(worker.tasks, "solve",
                        lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL))
    job = client.post("/v1/jobs", json=_instance(rng)[0]).json()
    burst(settings, redis)
    j = client.get(f"/v1/jobs/{job['id']}").json()
    assert j["status"] == "failed" and j["attempts"] == 2 and j["retries_left"] == 0, j
    assert j["error"] == ("the worker died while solving: its process was killed by signal 9 "
                          "(SIGKILL: kill -9, or the system ran out of memory) (2 attempts, "
                          "no retries left)"), j["error"]


def test_a_dead_workers_job_is_retried_at_once_then_failed_saying_how(client, settings,
                                                                      redis, rng):
    """recover_dead_worker (what `trifocal serve` calls when it reaps a worker): the job
    the dead worker was running is queued again at once with a retry used, and once no
    retry is left it fails saying how the worker died, every attempt counted; the dead
    worker is no longer registered, and a second call finds nothing to do."""
    from rq import Queue
    from rq.serializers import JSONSerializer

    from service.store import Keys
    from worker.main import build_worker, recover_dead_worker

    settings.retries = 1
    job = client.post("/v1/jobs", json=_instance(rng)[0]).json()

    def start(name):  # a worker takes the job (as its work loop does), then dies
        w = build_worker(redis, settings, name=name)
        w.register_birth()
        j, _ = Queue.dequeue_any(w.queues, None, connection=redis, serializer=JSONSerializer)
        assert j.id == job["id"]
        redis.incr(Keys(settings.key_prefix).attempts(j.id))
        w.prepare_execution(j)
        w.prepare_job_execution(j)
        assert client.get(f"/v1/jobs/{j.id}").json()["status"] == "running"
        assert redis.sismember(w.redis_workers_keys, w.key)
        return w

    w = start("dead-a")
    assert recover_dead_worker(redis, settings, "dead-a", -9) == [job["id"]]
    j = client.get(f"/v1/jobs/{job['id']}").json()
    assert j["status"] == "queued" and j["attempts"] == 1 and j["retries_left"] == 0, j
    assert not redis.sismember(w.redis_workers_keys, w.key)
    assert recover_dead_worker(redis, settings, "dead-a", -9) == []

    start("dead-b")
    assert recover_dead_worker(redis, settings, "dead-b", 1) == [job["id"]]
    j = client.get(f"/v1/jobs/{job['id']}").json()
    assert j["status"] == "failed" and j["attempts"] == 2 and j["ended_at"], j
    assert j["error"] == ("the worker died while solving: its process exited with status 1; "
                          "the worker log has the traceback (2 attempts, no retries left)"), j
    assert client.get("/readyz").status_code == 503  # no live worker left


def test_results_are_sent_as_the_worker_stored_them(client, settings, redis, rng):
    """The worker stores each result as JSON bytes (whole and real-only) outside rq's
    serializer; every route sends those bytes unparsed, and a job finished before that
    (its result in rq's return value, kept across a restart) is still served."""
    from rq.job import Job
    from rq.results import Result
    from rq.serializers import JSONSerializer

    from service.store import Keys

    a, _ = _instance(rng)
    job = client.post("/v1/jobs", json=a).json()
    bid = client.post("/v1/batches", json={"items": [a]}).json()["id"]
    burst(settings, redis)
    key = Keys(settings.key_prefix).result(job["id"])
    stored = redis.hgetall(key)
    assert set(stored) == {b"full", b"real"} and 0 < redis.ttl(key) <= settings.result_ttl_s
    full, real = json.loads(stored[b"full"]), json.loads(stored[b"real"])
    assert full["n_solutions"] == 160 and len(real["solutions"]) == real["n_real"] > 0
    assert real == {**full, "solutions": [s for s in full["solutions"] if s["real"]]}
    rq_job = Job.fetch(job["id"], connection=redis, serializer=JSONSerializer)
    assert rq_job.return_value() == {"stored": True}  # rq's serializer saw no result

    def served():
        return (client.get(f"/v1/jobs/{job['id']}").json()["result"],
                client.get(f"/v1/jobs/{job['id']}", params={"real_only": True}).json()["result"],
                client.post("/v1/solve", json=a, params={"wait_s": 0}).json()["result"],
                client.get(f"/v1/batches/{bid}/results",
                           params={"real_only": True}).json()["items"][0]["result"],
                client.get(f"/v1/jobs/{job['id']}/solutions",
                           params={"limit": 1000}).json()["solutions"])

    assert served() == (full, real, full, real, full["solutions"])
    r = client.get(f"/v1/jobs/{job['id']}")
    assert stored[b"full"] in r.content  # the very bytes
    # a job from before: no stored bytes, the result in rq's return value
    redis.delete(key)
    Result.create(rq_job, Result.Type.SUCCESSFUL, settings.result_ttl_s,
                  return_value={"result": full})
    assert served() == (full, real, full, real, full["solutions"])


def test_raw_json_splices_raw_values_unparsed():
    from service.responses import Raw, raw_json

    a, b = b'{"x":[1,2.50,"\\u00e9"]}', b"[true]"
    body = raw_json({"items": [{"r": Raw(a)}, {"r": Raw(b)}, {"r": None}],
                     "text": '"0:1" and 0:0'}).body
    assert body == (b'{"items":[{"r":' + a + b'},{"r":' + b + b'},{"r":null}],'
                    b'"text":"\\"0:1\\" and 0:0"}')
    with pytest.raises(TypeError):
        raw_json({"x": object()})


def test_certified_solve_through_the_service(client, settings, redis, example5):
    """options.certify through the API and a worker: Example 5's 160 solutions come back
    each with its certificate, 160 unique zeros, 18 proven real, status complete and
    certified."""
    payload = {**example5, "options": {"method": "optimal", "certify": True, "seed": 5}}
    r = client.post("/v1/jobs", json=payload)
    assert r.status_code == 202, r.text
    burst(settings, redis)
    j = client.get(f"/v1/jobs/{r.json()['id']}").json()
    assert j["status"] == "finished", j
    res = j["result"]
    assert res["status"] == "complete" and res["certified"] is True
    assert res["n_solutions"] == 160 and res["n_real"] == 18
    c = res["stats"]["certificates"]
    assert (c["unique_zero"], c["distinct"], c["real"], c["non_real"]) == (160, 160, 18, 142)
    assert all(s["certified"]["unique_zero"] for s in res["solutions"])
    assert sum(s["certified"]["real"] is True for s in res["solutions"]) == 18
