"""The progress lines a command prints while the trainer fits (issue #26: there were none)."""

from services.clients.trainer import job_progress


def job(status: str, progress: dict | None, started: float | None = 100.0) -> dict:
    return {"status": status, "progress": progress, "created": 90.0, "started": started, "demos": ["a", "b", "c"]}


def test_each_stage_reads_as_a_line():
    assert job_progress(job("queued", None, None), now=130) == "training: queued (3 demonstrations), 40 s"
    reading = {"done": 2, "total": 3, "stage": "reading demonstrations"}
    assert job_progress(job("running", reading), now=101) == "training: reading demonstrations 2/3, 1 s"
    densities = {"done": 12, "total": 30, "stage": "model densities"}
    assert job_progress(job("running", densities), now=140) == "training: model densities 12/30, 40 s"
    counting = {"done": 0, "total": 0, "stage": "model densities"}
    assert job_progress(job("running", counting), now=102) == "training: model densities, 2 s"
    gmm = {"done": 30, "total": 30, "stage": "gmm baseline"}
    assert job_progress(job("running", gmm), now=152) == "training: gmm baseline (30 densities fitted), 52 s"
