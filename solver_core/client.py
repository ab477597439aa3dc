"""Python client of the trifocal HTTP API (v1), on httpx: `Client` (sync) and
`AsyncClient` (asyncio), with the same calls.

    from solver_core.client import Client

    with Client("http://127.0.0.1:8000") as c:
        result = c.solve("examples/example5.json", progress=True)
        print(result["n_solutions"], result["n_real"])          # 160 18

Every call returns the API's JSON as plain dicts (the pinned result format of
README "Output"); every error response becomes an `ApiError` subclass carrying the
RFC 9457 problem+json body. A job that ends failed or cancelled raises `JobFailed`,
a wait that runs out of time `WaitTimeout`.

Each call is written once, as a generator of steps (an HTTP request, a pause, an item
to hand out); `Client` and `AsyncClient` only run the steps, so the two cannot drift.
"""

from __future__ import annotations

import asyncio
import json
import os
import time
from collections.abc import AsyncIterator, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import httpx

DEFAULT_URL = "http://127.0.0.1:8000"
ENDED = ("finished", "failed", "cancelled")
OPTION_NAMES = ("method", "seed", "real_only", "time_limit_s", "anchor_tries")
# Polling starts fast (a small solve ends in well under a second) and backs off to
# `poll_interval`, so a long solve costs a request a second, not five.
FIRST_POLL_S = 0.05
BATCH_PAGE = 200  # the API's largest page of batch results
SOLUTIONS_PAGE = 1000  # the API's largest page of solutions


# -- errors

class TrifocalError(Exception):
    """Base of every error this client raises."""


class ApiError(TrifocalError):
    """An error response. `problem` is its RFC 9457 body (type, title, status, detail,
    instance, errors: [{loc, msg}]); a body that is not problem+json is kept as
    {"status", "detail": <the text>}."""

    def __init__(self, response: httpx.Response, problem: dict):
        self.response = response
        self.problem = problem
        self.status = response.status_code
        self.detail = problem.get("detail")
        self.errors = problem.get("errors") or []
        msg = f"{self.status} {problem.get('title') or response.reason_phrase}"
        if self.detail:
            msg += f": {self.detail}"
        for e in self.errors[:5]:
            msg += f"\n  {e.get('loc')}: {e.get('msg')}"
        super().__init__(msg)


class Unauthorized(ApiError):
    """401: the server wants an API key (Client(api_key=...))."""


class NotFound(ApiError):
    """404: unknown, expired, or another key's job or batch."""


class Conflict(ApiError):
    """409: the job's state does not allow it (cancel a finished job, solutions of an
    unfinished one)."""


class PayloadTooLarge(ApiError):
    """413: the body is above the server's TRIFOCAL_MAX_BODY_BYTES."""


class InvalidInput(ApiError):
    """422 (and 400, 415): `errors` names each invalid element of the payload."""


class ServiceBusy(ApiError):
    """429 (queue full) or 503 (Redis unavailable); `retry_after` in seconds, if sent."""

    @property
    def retry_after(self) -> float | None:
        v = self.response.headers.get("Retry-After")
        try:
            return float(v) if v is not None else None
        except ValueError:
            return None


class NotAvailable(ApiError):
    """501: this server lacks the feature (e.g. pictures without matplotlib)."""


_BY_STATUS = {400: InvalidInput, 401: Unauthorized, 404: NotFound, 409: Conflict,
              413: PayloadTooLarge, 415: InvalidInput, 422: InvalidInput, 429: ServiceBusy,
              501: NotAvailable, 503: ServiceBusy}


class JobFailed(TrifocalError):
    """A job (or estimation) that ended failed or cancelled; `job` is its last state
    (status, error, and the partial result a time limit keeps)."""

    def __init__(self, job: dict):
        self.job = job
        self.status = job.get("status")
        self.error = job.get("error")
        super().__init__(f"job {job.get('id')} {self.status}"
                         + (f": {self.error}" if self.error else ""))


class WaitTimeout(TrifocalError):
    """wait(timeout=...) ran out; `job` is the last state seen (still queued/running)."""

    def __init__(self, job: dict, timeout: float):
        self.job = job
        super().__init__(f"job {job.get('id')} still {job.get('status')} after {timeout:g} s")


def raise_for_problem(response: httpx.Response) -> httpx.Response:
    """The response when it is a success, else the ApiError for its status."""
    if response.status_code < 400:
        return response
    try:
        body = response.json()
        problem = body if isinstance(body, dict) else {"detail": str(body)}
    except ValueError:
        problem = {"detail": response.text[:1000] or None}
    problem.setdefault("status", response.status_code)
    raise _BY_STATUS.get(response.status_code, ApiError)(response, problem)


# -- payloads

def load_payload(payload: dict | str | os.PathLike, **options) -> dict:
    """A payload dict from a dict or a JSON file's path, with `options` (method, seed,
    real_only, time_limit_s, anchor_tries; None: leave as is) merged into its
    "options". The input is not modified."""
    if isinstance(payload, (str, os.PathLike)):
        with open(payload, "rb") as f:
            payload = json.loads(f.read())
    if not isinstance(payload, dict):
        raise TypeError(f"a payload is a JSON object, not {type(payload).__name__}")
    unknown = set(options) - set(OPTION_NAMES)
    if unknown:
        raise TypeError(f"unknown option(s) {', '.join(sorted(unknown))}; "
                        f"expected {', '.join(OPTION_NAMES)}")
    given = {k: v for k, v in options.items() if v is not None}
    if not given:
        return payload
    return {**payload, "options": {**(payload.get("options") or {}), **given}}


def _job_id(job: dict | str) -> str:
    return job if isinstance(job, str) else job["id"]


# -- steps: what an operation asks its runner to do

@dataclass
class _Request:
    method: str
    url: str
    params: dict | None = None
    json: Any = None
    timeout: float | None = None  # None: the client's


@dataclass
class _Sleep:
    seconds: float


@dataclass
class _Item:
    value: Any


class _Progress:
    """A tqdm bar on stderr for a job's `progress` field: paths done of total when the
    job reports them (paths_done/paths_total, or done/total; eta_s), else its status,
    stage and elapsed time."""

    STAGE_ONLY = "{desc}: {elapsed}{postfix}"

    def __init__(self, enabled: bool, desc: str):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(desc=desc, unit=" paths", total=None, leave=False,
                            bar_format=self.STAGE_ONLY)

    def update(self, job: dict):
        if self.bar is None:
            return
        p = job.get("progress") or {}
        done = p.get("paths_done", p.get("done"))
        total = p.get("paths_total", p.get("total"))
        if isinstance(total, int) and total > 0 and self.bar.total != total:
            self.bar.total = total
            self.bar.bar_format = None  # a real bar from now on
        if isinstance(done, int) and done >= self.bar.n:
            self.bar.update(done - self.bar.n)
        post = {"status": job.get("status")}
        if p.get("stage"):
            post["stage"] = p["stage"]
        if isinstance(p.get("eta_s"), (int, float)):
            post["eta"] = f"{p['eta_s']:.0f}s"
        if done is None and isinstance(p.get("paths"), int):
            post["paths"] = p["paths"]
        self.bar.set_postfix(post, refresh=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


class _Ops:
    """The API's calls as step generators; `_run`/`_iter` of a subclass execute them."""

    def __init__(self, poll_interval: float):
        self.poll_interval = poll_interval

    def _submit(self, payload, options):
        r = yield _Request("POST", "/v1/jobs", json=load_payload(payload, **options))
        return r.json()

    def _get(self, job, result=True, real_only=False):
        r = yield _Request("GET", f"/v1/jobs/{_job_id(job)}",
                           params={"result": _flag(result), "real_only": _flag(real_only)})
        return r.json()

    def _wait_url(self, url, timeout, progress, real_only, desc):
        """Poll url (a job, or a resource answering like one) until it has ended; its
        final state with the result. JobFailed / WaitTimeout as documented."""
        bar = _Progress(progress, desc)
        start, pause = time.monotonic(), FIRST_POLL_S
        try:
            while True:
                r = yield _Request("GET", url, params={"result": "false"})
                job = r.json()
                bar.update(job)
                if job.get("status") in ENDED:
                    break
                left = None if timeout is None else timeout - (time.monotonic() - start)
                if left is not None and left <= 0:
                    raise WaitTimeout(job, timeout)
                yield _Sleep(pause if left is None else min(pause, left))
                pause = min(pause * 2, self.poll_interval)
        finally:
            bar.close()
        r = yield _Request("GET", url, params={"real_only": _flag(real_only)})
        job = r.json()
        if job.get("status") != "finished":
            raise JobFailed(job)
        return job

    def _wait(self, job, timeout, progress, real_only):
        jid = _job_id(job)
        return (yield from self._wait_url(f"/v1/jobs/{jid}", timeout, progress, real_only,
                                          f"job {jid[:8]}"))

    def _solve(self, payload, wait_s, timeout, progress, real_only, options):
        body = load_payload(payload, **options)
        params = {"real_only": _flag(real_only)}
        if wait_s is not None:
            params["wait_s"] = wait_s
        # the server holds the request up to wait_s (default 10, at most 60)
        r = yield _Request("POST", "/v1/solve", params=params, json=body,
                           timeout=(60.0 if wait_s is None else wait_s) + 30.0)
        job = r.json()
        if r.status_code == 202:
            job = yield from self._wait(job, timeout, progress, real_only)
        elif job.get("status") != "finished":
            raise JobFailed(job)
        return job["result"]

    def _cancel(self, job):
        r = yield _Request("DELETE", f"/v1/jobs/{_job_id(job)}")
        return r.json()

    def _plot(self, job, solution, size):
        params = {} if solution is None else {"solution": solution}
        if size is not None:
            params.update(width=int(size[0]), height=int(size[1]))
        r = yield _Request("GET", f"/v1/jobs/{_job_id(job)}/plot.png", params=params,
                           timeout=120.0)
        return r.content

    def _solutions(self, job, real_only, page_size):
        cursor = "0"
        while cursor is not None:
            r = yield _Request("GET", f"/v1/jobs/{_job_id(job)}/solutions",
                               params={"cursor": cursor, "limit": page_size,
                                       "real_only": _flag(real_only)})
            page = r.json()
            for s in page["solutions"]:
                yield _Item(s)
            cursor = page["next_cursor"]

    def _batch(self, payloads, options):
        items = [load_payload(p, **options) for p in payloads]
        r = yield _Request("POST", "/v1/batches", json={"items": items})
        return r.json()

    def _get_batch(self, batch):
        r = yield _Request("GET", f"/v1/batches/{_job_id(batch)}")
        return r.json()

    def _cancel_batch(self, batch):
        r = yield _Request("DELETE", f"/v1/batches/{_job_id(batch)}")
        return r.json()

    def _batch_results(self, batch, wait, real_only, page_size, timeout):
        """Items {index, job_id, status, error, result} in input order. wait: each page
        is polled until all its items have ended (unfinished ones are not skipped)."""
        bid = _job_id(batch)
        start, cursor = time.monotonic(), "0"
        while cursor is not None:
            pause = FIRST_POLL_S
            while True:
                r = yield _Request("GET", f"/v1/batches/{bid}/results",
                                   params={"cursor": cursor, "limit": page_size,
                                           "real_only": _flag(real_only)})
                page = r.json()
                if not wait or all(it["status"] in ENDED for it in page["items"]):
                    break
                if timeout is not None and time.monotonic() - start > timeout:
                    pending = next(it for it in page["items"] if it["status"] not in ENDED)
                    raise WaitTimeout({"id": pending["job_id"], "status": pending["status"]},
                                      timeout)
                yield _Sleep(pause)
                pause = min(pause * 2, self.poll_interval)
            for it in page["items"]:
                yield _Item(it)
            cursor = page["next_cursor"]

    def _estimate(self, points, lines, intrinsics, options, wait, timeout, progress):
        body = {"points": points, "lines": lines, "intrinsics": intrinsics,
                "options": options}
        r = yield _Request("POST", "/v1/estimations",
                           json={k: v for k, v in body.items() if v is not None})
        est = r.json()
        if not wait:
            return est
        url = r.headers.get("Location") or f"/v1/estimations/{est['id']}"
        if est.get("status") != "finished" or est.get("result") is None:
            est = yield from self._wait_url(url, timeout, progress, False,
                                            f"estimation {str(est.get('id', ''))[:8]}")
        return est["result"]


def _flag(v: bool) -> str:
    return "true" if v else "false"


def _headers(api_key: str | None) -> dict:
    return {"Authorization": f"Bearer {api_key}"} if api_key else {}


class Client(_Ops):
    """Synchronous client. base_url: the API (default http://127.0.0.1:8000);
    api_key: sent as a bearer token; timeout: seconds per request; poll_interval: the
    longest pause between polls; transport: an httpx transport (tests: ASGITransport)."""

    def __init__(self, base_url: str = DEFAULT_URL, *, api_key: str | None = None,
                 timeout: float = 30.0, poll_interval: float = 1.0,
                 transport: httpx.BaseTransport | None = None):
        super().__init__(poll_interval)
        self.http = httpx.Client(base_url=base_url, headers=_headers(api_key),
                                 timeout=timeout, transport=transport)

    def _send(self, req: _Request) -> httpx.Response:
        kw = {} if req.timeout is None else {"timeout": req.timeout}
        return raise_for_problem(self.http.request(req.method, req.url, params=req.params,
                                                   json=req.json, **kw))

    def _drive(self, gen):
        """Run a step generator: yields its items, returns its value."""
        reply = None
        while True:
            try:
                step = gen.send(reply)
            except StopIteration as stop:
                return stop.value
            reply = None
            if isinstance(step, _Request):
                reply = self._send(step)
            elif isinstance(step, _Sleep):
                time.sleep(step.seconds)
            else:
                yield step.value

    # -- calls
    def submit(self, payload: dict | str | os.PathLike, **options) -> dict:
        """Queue one instance (a payload dict, or a JSON file's path); the job (202, or
        an identical earlier job with deduplicated: true). options: method, seed,
        real_only, time_limit_s, anchor_tries, merged into the payload's options."""
        return _run_sync(self, self._submit(payload, options))

    def get(self, job: dict | str, *, result: bool = True, real_only: bool = False) -> dict:
        """The job's current state (with its result once finished, unless result=False)."""
        return _run_sync(self, self._get(job, result, real_only))

    def wait(self, job: dict | str, *, timeout: float | None = None, progress: bool = False,
             real_only: bool = False) -> dict:
        """Poll until the job ends; the finished job with its result. progress: a tqdm
        bar on stderr with the job's progress fields. JobFailed when it ends failed or
        cancelled, WaitTimeout after `timeout` seconds."""
        return _run_sync(self, self._wait(job, timeout, progress, real_only))

    def solve(self, payload: dict | str | os.PathLike, *, wait_s: float | None = None,
              timeout: float | None = None, progress: bool = False, real_only: bool = False,
              **options) -> dict:
        """Solve one instance: the result (n_solutions, n_real, solutions, ...). The
        server waits up to wait_s (POST /v1/solve), then this polls as wait()."""
        return _run_sync(self, self._solve(payload, wait_s, timeout, progress, real_only,
                                           options))

    def cancel(self, job: dict | str) -> dict:
        """Cancel a queued or running job (Conflict if it has already ended)."""
        return _run_sync(self, self._cancel(job))

    def solutions(self, job: dict | str, *, real_only: bool = False,
                  page_size: int = SOLUTIONS_PAGE) -> Iterator[dict]:
        """A finished job's solutions (real ones first), fetched a page at a time."""
        return self._drive(self._solutions(job, real_only, page_size))

    def plot(self, job: dict | str, *, solution: int | None = None,
             size: tuple[int, int] | None = None) -> bytes:
        """PNG of a finished job's real configurations (GET /v1/jobs/{id}/plot.png; the
        K-th alone with solution=K); NotAvailable when the server has no matplotlib."""
        return _run_sync(self, self._plot(job, solution, size))

    def batch(self, payloads: Iterable[dict | str | os.PathLike], **options) -> dict:
        """Queue many instances: the batch (id, size, counts, job_ids in input order)."""
        return _run_sync(self, self._batch(payloads, options))

    def get_batch(self, batch: dict | str) -> dict:
        """The batch's counts per status."""
        return _run_sync(self, self._get_batch(batch))

    def cancel_batch(self, batch: dict | str) -> dict:
        """Cancel the batch's jobs that have not started."""
        return _run_sync(self, self._cancel_batch(batch))

    def batch_results(self, batch: dict | str, *, wait: bool = True, real_only: bool = False,
                      page_size: int = BATCH_PAGE, timeout: float | None = None
                      ) -> Iterator[dict]:
        """The batch's items in input order ({index, job_id, status, error, result}),
        fetched a page at a time; wait: hold each item until its job has ended."""
        return self._drive(self._batch_results(batch, wait, real_only, page_size, timeout))

    def estimate(self, points=None, lines=None, intrinsics=None, options=None, *,
                 wait: bool = True, timeout: float | None = None,
                 progress: bool = False) -> dict:
        """Robust estimation from many correspondences (POST /v1/estimations): the
        result (cameras, inliers, ...) once finished; wait=False: the accepted job."""
        return _run_sync(self, self._estimate(points, lines, intrinsics, options, wait,
                                              timeout, progress))

    def close(self):
        self.http.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _run_sync(client: Client, gen):
    """Run an operation that hands out no items; its return value."""
    items = client._drive(gen)
    try:
        next(items)
    except StopIteration as stop:
        return stop.value
    raise AssertionError("an operation without items yielded one")


class AsyncClient(_Ops):
    """asyncio client: the calls of Client, as coroutines (the iterators as async
    iterators)."""

    def __init__(self, base_url: str = DEFAULT_URL, *, api_key: str | None = None,
                 timeout: float = 30.0, poll_interval: float = 1.0,
                 transport: httpx.AsyncBaseTransport | None = None):
        super().__init__(poll_interval)
        self.http = httpx.AsyncClient(base_url=base_url, headers=_headers(api_key),
                                      timeout=timeout, transport=transport)

    async def _send(self, req: _Request) -> httpx.Response:
        kw = {} if req.timeout is None else {"timeout": req.timeout}
        return raise_for_problem(await self.http.request(req.method, req.url,
                                                         params=req.params, json=req.json,
                                                         **kw))

    async def _drive(self, gen, out: list | None = None) -> AsyncIterator:
        reply = None
        while True:
            try:
                step = gen.send(reply)
            except StopIteration as stop:
                if out is not None:
                    out.append(stop.value)
                return
            reply = None
            if isinstance(step, _Request):
                reply = await self._send(step)
            elif isinstance(step, _Sleep):
                await asyncio.sleep(step.seconds)
            else:
                yield step.value

    async def _run(self, gen):
        out: list = []
        async for _ in self._drive(gen, out):
            raise AssertionError("an operation without items yielded one")
        return out[0]

    async def submit(self, payload, **options) -> dict:
        return await self._run(self._submit(payload, options))

    async def get(self, job, *, result: bool = True, real_only: bool = False) -> dict:
        return await self._run(self._get(job, result, real_only))

    async def wait(self, job, *, timeout: float | None = None, progress: bool = False,
                   real_only: bool = False) -> dict:
        return await self._run(self._wait(job, timeout, progress, real_only))

    async def solve(self, payload, *, wait_s: float | None = None,
                    timeout: float | None = None, progress: bool = False,
                    real_only: bool = False, **options) -> dict:
        return await self._run(self._solve(payload, wait_s, timeout, progress, real_only,
                                           options))

    async def cancel(self, job) -> dict:
        return await self._run(self._cancel(job))

    def solutions(self, job, *, real_only: bool = False,
                  page_size: int = SOLUTIONS_PAGE) -> AsyncIterator[dict]:
        return self._drive(self._solutions(job, real_only, page_size))

    async def plot(self, job, *, solution: int | None = None,
                   size: tuple[int, int] | None = None) -> bytes:
        return await self._run(self._plot(job, solution, size))

    async def batch(self, payloads, **options) -> dict:
        return await self._run(self._batch(payloads, options))

    async def get_batch(self, batch) -> dict:
        return await self._run(self._get_batch(batch))

    async def cancel_batch(self, batch) -> dict:
        return await self._run(self._cancel_batch(batch))

    def batch_results(self, batch, *, wait: bool = True, real_only: bool = False,
                      page_size: int = BATCH_PAGE, timeout: float | None = None
                      ) -> AsyncIterator[dict]:
        return self._drive(self._batch_results(batch, wait, real_only, page_size, timeout))

    async def estimate(self, points=None, lines=None, intrinsics=None, options=None, *,
                       wait: bool = True, timeout: float | None = None,
                       progress: bool = False) -> dict:
        return await self._run(self._estimate(points, lines, intrinsics, options, wait,
                                              timeout, progress))

    async def aclose(self):
        await self.http.aclose()

    async def __aenter__(self):
        return self

    async def __aexit__(self, *exc):
        await self.aclose()
