"""docker-compose.yml for real: the images built here, the stack brought up with three
workers, Example 5 solved through the published port, and a job that survives the kill
of the worker container solving it (rq's maintenance reruns it on another worker).

Where no image registry answers, the images come from Debian's packages: the base of
./scripts/docker-base (debootstrap + docker import, kept once built) and Redis from
Dockerfile.redis on it. TRIFOCAL_BASE_IMAGE / TRIFOCAL_REDIS_IMAGE name other images
instead (python:3.11-slim and redis:7-alpine where a registry answers).

Skips, saying why, when no Docker engine answers or no compose CLI is installed; any
other failure (a build, the stack, a job) fails. `./scripts/test compose` runs it; no
other tier does. Timings are printed (pytest -s) and kept in results/compose.md.
"""

import json
import os
import secrets
import shutil
import subprocess
import time

import httpx
import pytest

from tests.svc.conftest import ROOT
from tests.svc.stack import free_port
from tests.svc.test_compose import compose_cli

pytestmark = pytest.mark.compose

BASE = "trifocal-base:bookworm"
REDIS = "trifocal-redis:bookworm"
WORKERS = 3
# rq retries a dead worker's job once its heartbeat (monitoring + 60 s) has expired, at
# the next maintenance pass of a live worker: short intervals keep that ~65 s
INTERVAL_S = 2


def _engine_answers() -> str | None:
    """None when a Docker engine answers, else why not."""
    if shutil.which("docker") is None:
        return "no docker client on PATH"
    try:
        r = subprocess.run(["docker", "info", "--format", "{{.ServerVersion}}"],
                           capture_output=True, text=True, timeout=20)
    except subprocess.TimeoutExpired:
        return "`docker info` did not answer in 20 s"
    if r.returncode != 0 or not r.stdout.strip():
        return f"no Docker engine answers: {(r.stderr or r.stdout).strip()[-300:]}"
    return None


def _run(args, timeout_s, env=None, check=True) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    r = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s, env=env,
                       cwd=ROOT)
    took = time.monotonic() - t0
    if check and r.returncode != 0:
        raise AssertionError(f"{' '.join(args)} exited {r.returncode} after {took:.0f} s:\n"
                             f"{(r.stdout + r.stderr)[-4000:]}")
    return r, took


class Compose:
    """One compose project of the stack: its own name, secrets, loopback port."""

    def __init__(self, cli: list[str], base: str, redis_image: str):
        self.cli = cli
        self.project = f"tftest{secrets.token_hex(4)}"
        self.port = free_port()
        self.key = secrets.token_hex(16)
        env = {k: v for k, v in os.environ.items() if not k.startswith("TRIFOCAL_")}
        self.env = env | {
            "REDIS_PASSWORD": secrets.token_hex(16),
            "TRIFOCAL_API_KEYS": self.key,
            "TRIFOCAL_API_PUBLISH": f"127.0.0.1:{self.port}",
            "TRIFOCAL_BASE_IMAGE": base,
            "TRIFOCAL_REDIS_IMAGE": redis_image,
            "TRIFOCAL_THREADS": "1",
            "TRIFOCAL_WORKER_MONITORING_INTERVAL_S": str(INTERVAL_S),
            "TRIFOCAL_WORKER_MAINTENANCE_INTERVAL_S": str(INTERVAL_S),
        }
        self.url = f"http://127.0.0.1:{self.port}"

    def __call__(self, *args, timeout_s=300, check=True):
        return _run([*self.cli, "-p", self.project, "-f", str(ROOT / "docker-compose.yml"),
                     *args], timeout_s, env=self.env, check=check)

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=10,
                            headers={"Authorization": f"Bearer {self.key}"})

    def workers(self) -> list[str]:
        r, _ = self("ps", "-q", "worker")
        return r.stdout.split()

    def logs(self) -> str:
        r, _ = self("logs", "--no-color", "--tail", "40", timeout_s=60, check=False)
        return (r.stdout + r.stderr)[-6000:]


def _image_exists(name: str) -> bool:
    return subprocess.run(["docker", "image", "inspect", name],
                          capture_output=True).returncode == 0


@pytest.fixture(scope="module")
def stack():
    why = _engine_answers()
    if why:
        pytest.skip(f"compose stack test: {why}")
    cli = compose_cli()
    if cli is None:
        pytest.skip("compose stack test: a Docker engine answers, but no compose CLI is "
                    "installed (`docker compose` plugin or Debian's docker-compose)")
    timings = {}
    base = os.environ.get("TRIFOCAL_BASE_IMAGE")
    if not base:
        base = BASE
        _, timings["base_image_s"] = _run([str(ROOT / "scripts" / "docker-base")], 900)
    redis_image = os.environ.get("TRIFOCAL_REDIS_IMAGE")
    if not redis_image:
        redis_image = REDIS
        with open(ROOT / "Dockerfile.redis", "rb") as f:
            t0 = time.monotonic()
            r = subprocess.run(["docker", "build", "--build-arg", f"BASE_IMAGE={base}",
                                "-t", redis_image, "-"], stdin=f, capture_output=True,
                               timeout=600)
            timings["redis_image_s"] = time.monotonic() - t0
        assert r.returncode == 0, (r.stdout + r.stderr).decode()[-4000:]
    assert _image_exists(base) and _image_exists(redis_image)

    c = Compose(cli, base, redis_image)
    try:
        _, timings["image_build_s"] = c("build", timeout_s=1800)
        t0 = time.monotonic()
        c("up", "-d", "--scale", f"worker={WORKERS}", timeout_s=300)
        ready = None
        with c.client() as http:
            while time.monotonic() - t0 < 240:
                try:
                    r = http.get("/readyz")
                    if r.status_code == 200 and r.json()["workers"] == WORKERS:
                        ready = r.json()
                        break
                except httpx.HTTPError:
                    pass
                time.sleep(0.5)
        timings["up_to_ready_s"] = time.monotonic() - t0
        assert ready, f"/readyz not ready with {WORKERS} workers in 240 s:\n{c.logs()}"
        c.timings = timings
        yield c
    finally:
        c("down", "-v", "--remove-orphans", "-t", "10", timeout_s=300, check=False)
        print("\ncompose stack timings (s): " + json.dumps(
            {k: round(v, 1) for k, v in timings.items()}))


def _wait(http, job_id, until, timeout_s):
    end = time.monotonic() + timeout_s
    j = None
    while time.monotonic() < end:
        r = http.get(f"/v1/jobs/{job_id}", params={"result": "false"})
        if r.status_code == 200:
            j = r.json()
            if until(j):
                return j
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} still {j and j['status']} after {timeout_s} s")


def _example5(**options) -> dict:
    payload = json.loads((ROOT / "examples" / "example5.json").read_text())
    if options:
        payload["options"] = options
    return payload


def test_example5_through_the_published_port(stack):
    with stack.client() as http:
        t0 = time.monotonic()
        r = http.post("/v1/jobs", json=_example5())
        assert r.status_code in (200, 202), r.text
        job = _wait(http, r.json()["id"], lambda j: j["status"] in ("finished", "failed"),
                    180)
        stack.timings["example5_solve_s"] = time.monotonic() - t0
        assert job["status"] == "finished", (job, stack.logs())
        result = http.get(f"/v1/jobs/{job['id']}", params={"real_only": "true"}).json()
    res = result["result"]
    assert (res["status"], res["n_solutions"], res["n_real"]) == ("complete", 160, 18)


def _busy(container: str) -> bool:
    """The worker in this container is solving: its work horse, a forked
    `python -m worker`, runs beside it."""
    r = subprocess.run(["docker", "top", container, "-o", "pid,args"], capture_output=True,
                       text=True)  # docker-init -- python -m worker, the worker, its horse
    args = [ln.split(None, 1)[-1].strip() for ln in r.stdout.splitlines()[1:]]
    return args.count("python -m worker") >= 2


def test_a_killed_worker_container_job_survives(stack):
    """kill the container of the worker solving a job: rq's maintenance in a live worker
    reruns the job once its heartbeat has expired (monitoring interval + 60 s)."""
    workers = stack.workers()
    assert len(workers) == WORKERS
    with stack.client() as http:
        # the witness method: seconds of solving here, time to kill it mid-solve
        r = http.post("/v1/jobs", json=_example5(method="witness", seed=20261215))
        assert r.status_code in (200, 202), r.text
        job_id = r.json()["id"]
        _wait(http, job_id, lambda j: j["status"] == "running", 120)
        end = time.monotonic() + 30
        busy = []
        while not busy and time.monotonic() < end:
            busy = [w for w in workers if _busy(w)] or time.sleep(0.1) or []
        assert len(busy) == 1, f"one worker solving, found {busy}"
        running = http.get(f"/v1/jobs/{job_id}", params={"result": "false"}).json()
        assert running["status"] == "running", running
        t0 = time.monotonic()
        _run(["docker", "kill", busy[0]], 60)
        done = _wait(http, job_id, lambda j: j["status"] in ("finished", "failed"), 240)
        stack.timings["kill_to_finished_s"] = time.monotonic() - t0
        assert done["status"] == "finished", (done, stack.logs())
        assert done["attempts"] == 2, done
        result = http.get(f"/v1/jobs/{job_id}").json()["result"]
        assert (result["n_solutions"], result["n_real"]) == (160, 18)
        # a killed container stays down (restart: unless-stopped): the rerun was another's
        state = subprocess.run(["docker", "inspect", "-f", "{{.State.Status}}", busy[0]],
                               capture_output=True, text=True).stdout.strip()
        assert state == "exited", state
        ready = http.get("/readyz").json()
    assert ready["workers"] == WORKERS - 1, ready
