"""Settings of the training service (``MIMIC_*`` environment variables, command-line flags override them)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, SecretStr

from services.settings import ServiceSettings


class TrainerSettings(ServiceSettings):
    """Where demonstrations and models live, where to listen, who may write, and where to publish models.

    ``zenoh_connect=""`` turns Zenoh off: models are then only served over REST.
    """

    host: str = Field("127.0.0.1", description="address the HTTP server binds to")
    port: int = Field(8000, ge=1, le=65535, description="HTTP port")
    model_dir: Path | None = Field(None, description="model store directory (default: <data-dir>/models)")
    trainer_token: SecretStr | None = Field(
        None, description="bearer token required by write requests (env MIMIC_TRAINER_TOKEN); unset: no check"
    )
    workers: int = Field(1, ge=1, le=32, description="worker processes fitting models in parallel")
    max_pending_jobs: int = Field(32, ge=1, description="training jobs queued or running at once (more: 429)")
    keep_finished_jobs: int = Field(1000, ge=1, description="finished job records kept (the oldest are dropped)")
    max_body_bytes: int = Field(1 << 20, ge=1024, description="largest request body accepted (more: 413)")

    @property
    def model_store_dir(self) -> Path:
        return self.model_dir if self.model_dir is not None else self.data_dir / "models"
