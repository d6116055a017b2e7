"""The trainer's REST API from the outside: demonstrations, training jobs, models and their bundles.

    with TrainerClient("http://127.0.0.1:8000") as trainer:
        trainer.wait_healthy()
        usable = [d for d in trainer.demos() if d["usable"]]
        model_id = trainer.train({"demos": [d["id"] for d in usable]})   # POST, then poll the job
        blob = trainer.bundle(model_id)                                   # the model bundle's bytes

A trainer that restarts (a supervisor brings it back after a crash or a kill) is waited for: every request that
meets a connection error or a 5xx answer is sent again, twice a second, for up to ``retry_seconds`` (60 s), each
wait told to ``on_retry`` once. Every other failure, and one that outlasts the wait, is a RuntimeError saying what
the trainer answered.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import httpx

#: seconds a request waits for a trainer that went away (a restart takes a few)
RETRY_SECONDS = 60.0
#: seconds between attempts
RETRY_PERIOD = 0.5

#: seconds between two progress lines of a job whose stage and count have not changed
PROGRESS_EVERY = 10.0


def job_progress(job: dict, now: float | None = None) -> str:
    """One human-readable line of a training job's state (``GET /v1/training-jobs/{id}``), e.g.
    ``training: model densities 12/29, 40 s`` or ``training: gmm baseline (29 densities), 52 s``."""
    now = time.time() if now is None else now
    began = job.get("started") or job.get("created")  # queued: since it was accepted
    since = f", {now - began:.0f} s" if began else ""
    progress = job.get("progress") or {}
    stage, done, total = progress.get("stage", ""), progress.get("done", 0), progress.get("total", 0)
    if job["status"] == "queued" or not stage:
        return f"training: {job['status']} ({len(job['demos'])} demonstrations){since}"
    if stage == "reading demonstrations":
        return f"training: reading demonstrations {done}/{total}{since}"
    if stage == "model densities":
        return f"training: model densities {done}/{total}{since}" if total else f"training: model densities{since}"
    return f"training: {stage} ({total} densities fitted){since}"


class TrainerClient:
    """A small synchronous client; ``token`` is sent as the bearer token of write requests; ``on_retry`` hears,
    once per wait, that the trainer is unreachable and is being waited for."""

    def __init__(self, base_url: str, token: str | None = None, timeout: float = 30.0,
                 retry_seconds: float = RETRY_SECONDS, on_retry: Callable[[str], None] | None = None):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=base_url, timeout=timeout, headers=headers)
        self.base_url = base_url
        self.retry_seconds = retry_seconds
        self.on_retry = on_retry

    def __enter__(self) -> TrainerClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _request(self, method: str, path: str, **kwargs) -> httpx.Response:
        """``method path``, sent again while the trainer is unreachable or answers 5xx, for up to
        ``retry_seconds``; the last answer (any status below 500), or RuntimeError when the wait runs out."""
        deadline, told = time.monotonic() + self.retry_seconds, False
        while True:
            try:
                response = self._http.request(method, path, **kwargs)
                if response.status_code < 500:
                    return response
                problem = f"{response.status_code} {response.text[:200]}"
            except httpx.TransportError as error:
                problem = f"{type(error).__name__}: {error}"
            if time.monotonic() + RETRY_PERIOD > deadline:
                raise RuntimeError(f"{method} {self.base_url}{path}: the trainer did not answer within "
                                   f"{self.retry_seconds:.0f} s ({problem})")
            if not told and self.on_retry is not None:
                self.on_retry(f"trainer at {self.base_url} unreachable on {method} {path} ({problem}); waiting up "
                              f"to {self.retry_seconds:.0f} s for it to come back")
            told = True
            time.sleep(RETRY_PERIOD)

    def _get(self, path: str) -> httpx.Response:
        response = self._request("GET", path)
        if response.status_code != 200:
            raise RuntimeError(f"GET {self.base_url}{path}: {response.status_code} {response.text[:500]}")
        return response

    def wait_healthy(self, timeout: float = 60.0) -> None:
        """Block until ``/healthz`` answers 200 (the HTTP server may come up after the process)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                if self._http.get("/healthz").status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"trainer at {self.base_url} not healthy after {timeout:.0f} s")
            time.sleep(0.2)

    def demos(self) -> list[dict]:
        """The recorded demonstrations (``GET /v1/demos``), oldest first."""
        return self.demos_response()["data"]

    def demos_response(self) -> dict:
        """``GET /v1/demos`` whole: the demonstrations, their count and the loggers' write errors."""
        return self._get("/v1/demos").json()

    def model(self, model_id: str) -> dict:
        """A model's record (``GET /v1/models/{id}``)."""
        return self._get(f"/v1/models/{model_id}").json()

    def bundle(self, model_id: str) -> bytes:
        """A model's bundle (``GET /v1/models/{id}/blob``)."""
        return self._get(f"/v1/models/{model_id}/blob").content

    def train(self, body: dict, timeout: float = 600.0, resubmissions: int = 2,
              progress: Callable[[str], None] | None = None) -> str:
        """POST a training job and poll it until it succeeds; returns the model id. A trainer that restarts
        meanwhile has forgotten its jobs (they live in its memory; models are on disk): the job is submitted again
        once it is back, at most ``resubmissions`` times. ``progress`` gets a line (``job_progress``) whenever the
        job's stage or count changes, at least every ``PROGRESS_EVERY`` seconds, and one naming the duplicates the
        trainer left out."""
        deadline = time.monotonic() + timeout
        for attempt in range(resubmissions + 1):
            response = self._request("POST", "/v1/training-jobs", json=body)
            if response.status_code != 202:
                raise RuntimeError(f"training request refused: {response.status_code} {response.text[:2000]}")
            dropped = response.json().get("dropped") or {}
            if dropped and progress is not None:
                progress(f"training: {len(dropped)} duplicate demonstration(s) left out: "
                         + "; ".join(f"{demo_id}: {why}" for demo_id, why in dropped.items()))
            model_id = self._follow(response.headers["Location"], deadline, progress)
            if model_id is not None:
                return model_id
            self.wait_healthy(timeout=max(deadline - time.monotonic(), 1.0))
        raise RuntimeError(f"the trainer restarted during each of {resubmissions + 1} training jobs")

    def _follow(self, location: str, deadline: float, progress: Callable[[str], None] | None = None) -> str | None:
        """Poll a job until it succeeds (its model id); None when the trainer went away or forgot it."""
        told, told_at = None, 0.0
        while True:
            try:
                response = self._http.get(location)
            except httpx.TransportError:
                return None
            if response.status_code == 404:
                return None
            if response.status_code != 200:
                raise RuntimeError(f"GET {self.base_url}{location}: {response.status_code} {response.text[:500]}")
            job = response.json()
            if progress is not None:
                state = (job["status"], job.get("progress"))
                if state[0] != "succeeded" and (state != told or time.monotonic() - told_at >= PROGRESS_EVERY):
                    progress(job_progress(job))
                    told, told_at = state, time.monotonic()
            if job["status"] == "succeeded":
                return job["model_id"]
            if job["status"] == "failed":
                raise RuntimeError(f"training job {job['id']} failed: {job['error']}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"training job {job['id']} still {job['status']} after the timeout")
            time.sleep(0.2)
