"""Batches of small instances in chunk jobs (service/chunks.py): the plan, one queue
entry per chunk, per-item results in input order equal to direct solves, dedup,
cancellation, a retried chunk resuming, and a chunk that ends without running its
items making them failed (never lost)."""

import json
import time
import zlib

import numpy as np
import pytest
from rq import Queue
from rq.job import Job, JobStatus
from rq.serializers import JSONSerializer

from service import chunks
from service.store import Keys
from solver_core.settings import Settings
from tests.svc.conftest import burst

PROBLEM = "3PPP+1PPL"


def anchor_payloads(n, seed=5, family="forward"):
    """n anchor-method instances of one scene family (the anchor sets' distribution)."""
    from solver_core import anchors as an

    kinds = an.LAYOUTS[PROBLEM].kinds
    S = an.scene_samples(PROBLEM, (family,), n, seed=seed, noise_px=0.0)
    return [{"correspondences": [{"type": k, "views": [[float(x) for x in v]
                                                        for v in S.data[i][c]]}
                                 for c, k in enumerate(kinds)],
             "options": {"method": "anchor", "seed": 7}} for i in range(n)]


# ----------------------------------------------------------------------------------
# the plan (no Redis)


def test_plan_groups_small_items_and_leaves_big_ones_alone():
    s = Settings(batch_chunk_s=1.0)
    secs = [0.005] * 100 + [0.6, 5.0]
    solo, groups = chunks.plan(secs, s)
    assert solo == [100, 101]  # expected ≥ half a chunk: a job each
    assert sorted(i for g in groups for i in g) == list(range(100))
    assert all(g == sorted(g) for g in groups)  # input order inside a chunk
    assert len(groups) >= chunks.MIN_CHUNKS  # every worker gets some of the batch
    # a chunk stops at about batch_chunk_s of expected solving
    solo, groups = chunks.plan([0.1] * 40, s)
    assert not solo and max(len(g) for g in groups) == 10


def test_plan_fixed_sizes_and_no_chunks():
    assert chunks.plan([0.005] * 5, Settings(batch_chunk_items=1)) == ([0, 1, 2, 3, 4], [])
    solo, groups = chunks.plan([0.005] * 7 + [9.0], Settings(batch_chunk_items=3))
    assert groups == [[0, 1, 2], [3, 4, 5]] and solo == [6, 7]  # a chunk of one: solo
    # few small items: no chunk of one
    assert chunks.plan([0.005] * 3, Settings()) == ([0, 1, 2], [])


def test_item_hashes_are_what_rq_writes(settings, redis):
    """chunks.item_hashes builds each item's hash without an rq Job per item: it must be
    field for field Job.to_dict of the Job rq would create (and read back by rq as the
    same job), for items of different functions, time limits, metas and retry rules."""
    from rq import Retry

    q = _queue(settings, redis)
    pays = anchor_payloads(3)
    datas = [
        Queue.prepare_data("worker.tasks.solve_job", args=(pays[0],), timeout=65,
                           result_ttl=100, failure_ttl=100, ttl=None, job_id="a1",
                           meta={"scope": "s", "chunk": "c1", "n": 1}, retry=Retry(max=2),
                           description="solve 3PPP+1PPL"),
        Queue.prepare_data("worker.tasks.solve_job", args=(pays[1],), timeout=65,
                           result_ttl=100, failure_ttl=100, ttl=None, job_id="a2",
                           meta={"scope": "s", "chunk": "c1", "n": 2}, retry=Retry(max=2),
                           description="solve 3PPP+1PPL"),
        Queue.prepare_data("worker.tasks.solve_job", args=(pays[2],), timeout=7,
                           result_ttl=50, failure_ttl=60, ttl=None, job_id="a3",
                           meta={"scope": "t"}, retry=None, description="solve 1PPP+4PPL"),
        Queue.prepare_data("worker.tasks.estimate_job", args=({"points": [[1.5, 2]]},),
                           timeout=30, result_ttl=100, failure_ttl=100, ttl=None,
                           job_id="a4", meta={"scope": "s", "kind": "estimation"},
                           retry=Retry(max=1), description="estimation"),
    ]
    lean = chunks.item_hashes(q, datas)
    for d, m in zip(datas, lean):
        job = q.create_job(d.func, args=d.args, kwargs=d.kwargs, timeout=d.timeout,
                           result_ttl=d.result_ttl, ttl=d.ttl, failure_ttl=d.failure_ttl,
                           description=d.description, job_id=d.job_id, meta=d.meta,
                           status=JobStatus.QUEUED, retry=d.retry)
        ref = job.to_dict()
        assert set(m) == set(ref), d.job_id
        for f in ref:
            if f in ("data", "meta"):  # the same JSON values (orjson's spacing)
                dec = (lambda b: JSONSerializer.loads(_inflate(b))) if f == "data" \
                    else JSONSerializer.loads
                assert dec(m[f]) == dec(ref[f]), (d.job_id, f)
            elif f != "created_at":  # a batch's items share one creation time
                assert m[f] == ref[f], (d.job_id, f)
    with redis.pipeline() as pipe:
        assert chunks.save_items(q, datas, pipe, 100) == 4
        pipe.execute()
    for d in datas:
        back = Job.fetch(d.job_id, connection=redis, serializer=JSONSerializer)
        assert back.func_name == d.func and list(back.args) == list(d.args)
        assert back.meta == d.meta and back.timeout == d.timeout
        assert back.get_status() == JobStatus.QUEUED
        assert back.retries_left == (d.retry.max if d.retry else None)
        assert 0 < redis.ttl(Job.key_for(d.job_id)) <= 100
        redis.delete(Job.key_for(d.job_id))


def _inflate(b: bytes) -> bytes:
    """Job.data as rq's restore reads it: compressed (rq's own) or not (save_items')."""
    try:
        return zlib.decompress(b)
    except zlib.error:
        return b


def test_a_chunk_reads_its_items_payload_and_meta(settings, redis):
    """worker.chunk_tasks.fetch_items: the payload and meta of each item that still
    exists, from save_items' uncompressed data and from rq's compressed data."""
    from worker.chunk_tasks import fetch_items

    q = _queue(settings, redis)
    pays = anchor_payloads(2)
    datas = [Queue.prepare_data("worker.tasks.solve_job", args=(p,), timeout=65,
                                result_ttl=100, failure_ttl=100, ttl=None, job_id=f"f{i}",
                                meta={"scope": "s", "i": i}, description="solve")
             for i, p in enumerate(pays)]
    with redis.pipeline() as pipe:
        chunks.save_items(q, datas, pipe, 100)
        pipe.execute()
    raw = JSONSerializer.dumps(["worker.tasks.solve_job", None, [pays[1]], {}])
    assert redis.hget(Job.key_for("f0"), "data")[:1] == b"["  # save_items': uncompressed
    redis.hset(Job.key_for("f1"), "data", zlib.compress(raw))  # as rq writes it
    try:
        got = fetch_items(redis, ["f0", "gone", "f1"])
        assert [g.id for g in got] == ["f0", "f1"]  # a missing hash is skipped
        assert [g.payload for g in got] == pays
        assert [g.meta for g in got] == [{"scope": "s", "i": 0}, {"scope": "s", "i": 1}]
    finally:
        redis.delete(Job.key_for("f0"), Job.key_for("f1"))


# ----------------------------------------------------------------------------------
# the API and a worker


def _queue(settings, redis):
    return Queue(settings.queue, connection=redis, serializer=JSONSerializer)


def test_a_batch_of_small_items_is_a_few_chunk_jobs_with_per_item_results(
        client, settings, redis):
    from solver_core.solve import solve

    items = anchor_payloads(40)
    items.append(items[3])  # a duplicate shares its job
    r = client.post("/v1/batches", json={"items": items})
    assert r.status_code == 202, r.text
    b = r.json()
    ids = b["job_ids"]
    assert ids[40] == ids[3] and len(set(ids)) == 40
    q = _queue(settings, redis)
    queued = [Job.fetch(j, connection=redis, serializer=JSONSerializer) for j in q.job_ids]
    assert all(j.func_name == chunks.CHUNK_TASK for j in queued)
    assert chunks.MIN_CHUNKS <= len(queued) <= 10  # not 40 queue entries
    assert sorted(i for j in queued for i in j.args[0]) == sorted(set(ids))
    # an item's hash expires like a result (it never ends if its chunk fails)
    assert 0 < redis.ttl(Job.key_for(ids[0])) <= settings.result_ttl_s
    # each item is a job a user can read while it waits
    one = client.get(f"/v1/jobs/{ids[0]}").json()
    assert one["status"] == "queued" and one["batch_id"] == b["id"]
    assert client.get(f"/v1/batches/{b['id']}").json()["counts"]["queued"] == 41

    burst(settings, redis)

    counts = client.get(f"/v1/batches/{b['id']}").json()["counts"]
    assert counts["finished"] == 41, counts
    got = []
    cursor = 0
    while cursor is not None:
        page = client.get(f"/v1/batches/{b['id']}/results",
                          params={"cursor": cursor, "limit": 15}).json()
        got += page["items"]
        cursor = page["next_cursor"] and int(page["next_cursor"])
    assert [g["index"] for g in got] == list(range(41))
    assert [g["job_id"] for g in got] == ids
    # the same answer as solving each payload directly (seeded: reproducible)
    for g, p in zip(got[:10], items[:10]):
        direct = solve(p).to_json()
        res = g["result"]
        assert res["status"] == direct["status"] and res["n_solutions"] == direct["n_solutions"]
        for a, d in zip(res["solutions"], direct["solutions"]):
            assert np.allclose(a["cameras"], d["cameras"], atol=1e-12)
    assert sum(g["result"]["n_solutions"] > 0 for g in got) >= 10  # the anchors reach some
    job = client.get(f"/v1/jobs/{ids[5]}").json()
    assert job["attempts"] == 1 and job["ended_at"] and job["progress"]["stage"] == "done"
    keys = Keys(settings.key_prefix)
    for key in (Job.key_for(ids[5]), keys.result(ids[5]), keys.attempts(ids[5])):
        assert 0 < redis.ttl(key) <= settings.result_ttl_s, key
    # the workers measured the method's seconds: the next batch is planned from them
    measured = redis.hget(Keys(settings.key_prefix).item_seconds, f"{PROBLEM}:anchor")
    assert measured is not None and 0 < float(measured) < 1.0


def test_cancel_a_chunked_batch_before_it_runs(client, settings, redis):
    b = client.post("/v1/batches", json={"items": anchor_payloads(12, seed=9)}).json()
    single = client.delete(f"/v1/jobs/{b['job_ids'][0]}").json()
    assert single["status"] == "cancelled" and single["ended_at"]
    out = client.delete(f"/v1/batches/{b['id']}").json()
    assert out["counts"]["cancelled"] == 12, out
    burst(settings, redis)  # the chunks run and skip every item
    counts = client.get(f"/v1/batches/{b['id']}").json()["counts"]
    assert counts["cancelled"] == 12 and counts["finished"] == 0
    assert all(0 < redis.ttl(Job.key_for(j)) <= settings.result_ttl_s for j in b["job_ids"])
    page = client.get(f"/v1/batches/{b['id']}/results", params={"limit": 12}).json()
    assert all(it["status"] == "cancelled" and it["result"] is None for it in page["items"])


def test_a_retried_chunk_resumes(client, settings, redis):
    """A chunk run again after its worker died skips the items it finished and reruns
    the one it had started (attempts 2)."""
    settings.batch_chunk_items = 4
    b = client.post("/v1/batches", json={"items": anchor_payloads(4, seed=11)}).json()
    ids = b["job_ids"]
    keys = Keys(settings.key_prefix)
    # the first attempt: items 0 and 1 finished (a marker result), item 2 started
    for i in (0, 1, 2):
        redis.hset(Job.key_for(ids[i]), "status", "started")
        redis.incr(keys.attempts(ids[i]))
    for i in (0, 1):
        redis.hset(Job.key_for(ids[i]), "status", "finished")
        redis.hset(keys.result(ids[i]), mapping={"full": b'{"marker":1}', "real": b"{}"})
    burst(settings, redis)
    jobs = [client.get(f"/v1/jobs/{i}").json() for i in ids]
    assert [j["status"] for j in jobs] == ["finished"] * 4
    assert [j["attempts"] for j in jobs] == [1, 1, 2, 1]
    assert jobs[0]["result"] == {"marker": 1}  # not solved again
    assert jobs[2]["result"]["problem"] == PROBLEM


@pytest.mark.parametrize("end", ["failed", "gone"])
def test_items_of_a_chunk_that_ended_without_them_are_failed(client, settings, redis, end):
    settings.batch_chunk_items = 3
    b = client.post("/v1/batches", json={"items": anchor_payloads(3, seed=13)}).json()
    q = _queue(settings, redis)
    (cid,) = q.job_ids
    chunk = Job.fetch(cid, connection=redis, serializer=JSONSerializer)
    q.remove(chunk)
    if end == "failed":  # what rq records when its last retry's worker died
        redis.hset(chunk.key, mapping={
            "status": JobStatus.FAILED.value,
            "exc_info": "Worker process terminated unexpectedly; waitpid returned 9"})
    else:
        redis.delete(chunk.key)
    counts = client.get(f"/v1/batches/{b['id']}").json()["counts"]
    assert counts["failed"] == 3 and counts["queued"] == 0, counts
    j = client.get(f"/v1/jobs/{b['job_ids'][1]}").json()
    assert j["status"] == "failed"
    assert ("killed by signal 9" in j["error"]) if end == "failed" else ("lost" in j["error"])
    page = client.get(f"/v1/batches/{b['id']}/results").json()
    assert [it["status"] for it in page["items"]] == ["failed"] * 3
    # the waits (POST /v1/solve of an identical payload) see it too: they return
    import asyncio

    from service.store import Store

    async def seen():
        store = Store(redis, settings)
        t0 = time.monotonic()
        await store.wait(b["job_ids"][0], "public", 5.0)
        return await store.status(b["job_ids"][0], "public"), time.monotonic() - t0

    status, waited = asyncio.run(seen())
    assert status == "failed" and waited < 1.0  # at once, not after the 5 s
    # a new identical batch is not deduplicated onto failed items: it runs
    again = client.post("/v1/batches", json={"items": anchor_payloads(3, seed=13)}).json()
    assert not set(again["job_ids"]) & set(b["job_ids"])


def test_big_items_stay_jobs_of_their_own(client, settings, redis, example5):
    b = client.post("/v1/batches", json={"items": [example5, example5 | {
        "options": {"seed": 3}}]}).json()
    q = _queue(settings, redis)
    assert sorted(q.job_ids) == sorted(b["job_ids"])
    assert all(json.loads(redis.hget(Job.key_for(j), "meta")).get("chunk") is None
               for j in b["job_ids"])
