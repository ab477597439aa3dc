"""A live trifocal stack on loopback for fault, load and service benchmarks: its own
redis-server (TCP, append-only, fsync always), the API under uvicorn, and N worker
processes, each a real process that can be killed and restarted. Everything stops in
close() (and in __exit__), so tests and scripts stop by themselves.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def redis_binary() -> str:
    from service.serve import redis_server_binary

    exe = redis_server_binary()
    if exe is None:
        raise RuntimeError("no redis-server binary")
    return exe


class Stack:
    def __init__(self, directory: Path, workers: int = 1, env: dict | None = None,
                 quiet: bool = True, appendfsync: str = "always", root: Path = ROOT):
        """root: the checkout whose service, worker and solver the processes run (another
        one for a paired benchmark against it; the same virtualenv)."""
        self.root = Path(root)
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.redis_port, self.api_port = free_port(), free_port()
        tag = uuid.uuid4().hex[:8]
        self.env = dict(os.environ)
        self.env.update({
            "REDIS_URL": f"redis://127.0.0.1:{self.redis_port}/0",
            "TRIFOCAL_KEY_PREFIX": f"stack-{tag}", "TRIFOCAL_QUEUE": f"stack-{tag}",
            "TRIFOCAL_WORKER_MONITORING_INTERVAL_S": "2",
            "TRIFOCAL_WORKER_MAINTENANCE_INTERVAL_S": "2",
            "TRIFOCAL_THREADS": "1", "PYTHONPATH": str(self.root),
        })
        self.env.update(env or {})
        self.n_workers = workers
        self.quiet = quiet
        # always: a kill -9 of Redis loses nothing (the fault tests); everysec is
        # trifocal serve's embedded Redis (the benchmarks)
        self.appendfsync = appendfsync
        self.redis: subprocess.Popen | None = None
        self.api: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []
        self.url = f"http://127.0.0.1:{self.api_port}"

    # -- processes
    def _popen(self, args, log):
        out = open(self.dir / log, "ab")
        return subprocess.Popen(args, cwd=self.root, env=self.env, stdin=subprocess.DEVNULL,
                                stdout=out, stderr=subprocess.STDOUT)

    def start_redis(self):
        self.redis = self._popen(
            [redis_binary(), "--port", str(self.redis_port), "--bind", "127.0.0.1",
             "--dir", str(self.dir), "--appendonly", "yes", "--appendfsync", self.appendfsync,
             "--save", ""], "redis.log")
        import redis

        r = redis.Redis(port=self.redis_port)
        end = time.monotonic() + 20
        while time.monotonic() < end:
            try:
                if r.ping():
                    return
            except redis.RedisError:
                time.sleep(0.05)
        raise RuntimeError("redis did not start")

    def stop_redis(self, sig=signal.SIGTERM):
        _stop(self.redis, sig)

    def start_api(self):
        self.api = self._popen([sys.executable, "-m", "uvicorn", "--factory",
                                "service.app:create_app", "--host", "127.0.0.1", "--port",
                                str(self.api_port), "--log-level", "warning"], "api.log")
        self.wait_http("/healthz")

    def stop_api(self, sig=signal.SIGTERM):
        _stop(self.api, sig)

    def start_worker(self) -> subprocess.Popen:
        p = self._popen([sys.executable, "-m", "worker"], f"worker{len(self.workers)}.log")
        self.workers.append(p)
        return p

    def start(self, wait_ready: bool = True):
        self.start_redis()
        self.start_api()
        for _ in range(self.n_workers):
            self.start_worker()
        if wait_ready:
            self.wait_http("/readyz", timeout_s=120)
        return self

    def wait_http(self, path, timeout_s=30.0):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                if httpx.get(self.url + path, timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise RuntimeError(f"{path} not ready after {timeout_s} s")

    def client(self, **kw) -> httpx.Client:
        """An httpx client of the API (timeout 30 s unless kw names another)."""
        return httpx.Client(base_url=self.url, **{"timeout": 30, **kw})

    def close(self):
        for w in self.workers:
            _stop(w, signal.SIGTERM)
        _stop(self.api, signal.SIGTERM)
        _stop(self.redis, signal.SIGTERM)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()


def _stop(p, sig=signal.SIGTERM, timeout_s=20):
    if p is None or p.poll() is not None:
        return
    p.send_signal(sig)
    try:
        p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(5)


def children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def wait_terminal(client: httpx.Client, job_ids, timeout_s: float, poll_s: float = 0.25,
                  tolerate_errors: bool = True) -> dict[str, dict]:
    """Poll until every job is finished, failed or cancelled; returns {id: job}."""
    left = set(job_ids)
    out = {}
    end = time.monotonic() + timeout_s
    while left and time.monotonic() < end:
        for jid in list(left):
            try:
                r = client.get(f"/v1/jobs/{jid}", params={"result": False})
            except httpx.HTTPError:
                if not tolerate_errors:
                    raise
                continue
            if r.status_code == 200 and r.json()["status"] in ("finished", "failed",
                                                               "cancelled"):
                out[jid] = r.json()
                left.discard(jid)
        if left:
            time.sleep(poll_s)
    return out


def instance(rng, name="1PPP+4PPL"):
    """A real synthetic scene's correspondences as a payload, and the scene."""
    from solver_core.geometry import synthetic_scene
    from solver_core.problems import REGISTRY

    p = REGISTRY[name]
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    payload = {"correspondences": [{"type": k, "views": [list(map(float, v)) for v in vs]}
                                   for k, vs in corr]}
    return payload, scene
