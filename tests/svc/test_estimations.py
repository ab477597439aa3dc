"""POST /v1/estimations on a real Redis: validation naming the element, the job
lifecycle (202 + Location, dedup, cancel with ended_at), and a run by a worker (rq's,
in this process) whose result is the scene's cameras."""

import json

import numpy as np
import pytest

from solver_core.scenes import pose_errors_deg, robust_instance
from tests.svc.conftest import burst

pytestmark = pytest.mark.redis


@pytest.fixture(scope="module")
def instance():
    return robust_instance("sideways", 31, 0, 120, 20, 1.0, 0.25, options={"seed": 4})


def _problem(r):
    assert r.headers["content-type"].startswith("application/problem+json")
    return r.json()


@pytest.mark.parametrize("mutate, loc", [
    (lambda q: q["points"][7].__setitem__(0, [1.0, None]), "points[7][0]"),
    (lambda q: q["lines"][2].__setitem__(1, [3.0, 4.0, 3.0, 4.0]), "lines[2][1]"),
    (lambda q: q["options"].update(solver="fastest"), "options.solver"),
    (lambda q: q.update(points=q["points"][:2], lines=[]), "points"),
    (lambda q: q["options"].update(max_iterations=10**9), "options.max_iterations"),
])
def test_bad_requests_are_422_naming_the_element(client, instance, mutate, loc):
    q = json.loads(json.dumps(instance.request))
    mutate(q)
    r = client.post("/v1/estimations", json=q)
    assert r.status_code == 422, r.text
    assert loc in [e["loc"] for e in _problem(r)["errors"]]


def test_not_json_is_refused(client):
    r = client.post("/v1/estimations", content=b"points=1",
                    headers={"content-type": "text/plain"})
    assert r.status_code == 415
    r = client.post("/v1/estimations", content=b"{nope",
                    headers={"content-type": "application/json"})
    assert r.status_code == 422 and "invalid JSON" in _problem(r)["errors"][0]["msg"]


def test_lifecycle_dedup_and_cancel(client, instance):
    q = json.loads(json.dumps(instance.request))
    q["options"]["seed"] = 99  # a request of its own (the worker test runs seed 4)
    r = client.post("/v1/estimations", json=q)
    assert r.status_code == 202
    est = r.json()
    assert r.headers["location"] == f"/v1/estimations/{est['id']}"
    assert est["status"] == "queued" and est["problem"] == "estimation"
    again = client.post("/v1/estimations", json=q)
    assert again.status_code == 200 and again.json()["deduplicated"]
    assert again.json()["id"] == est["id"]
    assert client.get(f"/v1/jobs/{est['id']}/solutions").status_code == 409
    gone = client.delete(f"/v1/estimations/{est['id']}")
    assert gone.status_code == 200
    v = client.get(f"/v1/estimations/{est['id']}").json()
    assert v["status"] == "cancelled" and v["ended_at"] is not None
    assert v["progress"]["stage"] == "cancelled"
    assert client.get("/v1/estimations/0123456789abcdef0123456789abcdef").status_code == 404


def test_a_worker_estimates_the_scene(client, settings, redis, instance):
    r = client.post("/v1/estimations", json=instance.request)
    assert r.status_code in (200, 202)
    est_id = r.json()["id"]
    burst(settings, redis)
    v = client.get(f"/v1/estimations/{est_id}").json()
    assert v["status"] == "finished", v
    res = v["result"]
    assert res["status"] == "ok" and res["stats"]["seed"] == 4
    assert pose_errors_deg(np.array(res["cameras"]), instance.scene)["max"] < 2.0
    inl = np.array(res["inliers"]["points"])
    assert len(inl) == 120 and not (inl & instance.outlier_points).any()
    assert v["progress"]["stage"] == "done" and v["progress"]["samples"] == res["iterations"]
    # a job id of another kind is not an estimation
    r = client.post("/v1/jobs", json={"correspondences": [
        {"type": "PPP", "views": [[0.1, 0.2, 1], [0.3, 0.1, 1], [0.2, 0.2, 1]]}] * 3 + [
        {"type": "PPL", "views": [[0.1, 0.25, 1], [0.3, 0.2, 1], [1, 0, 0.1]]}]})
    assert r.status_code in (200, 202), r.text
    assert client.get(f"/v1/estimations/{r.json()['id']}").status_code == 404
