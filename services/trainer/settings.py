"""Settings of the training service (``MIMIC_*`` environment variables, command-line flags override them)."""

from __future__ import annotations

import ipaddress
from pathlib import Path

from pydantic import Field, PrivateAttr, SecretStr, model_validator

from services.security.auth import require_private
from services.settings import ServiceSettings
from services.trainer.jobs import DASK_EXECUTOR, PROCESS_EXECUTOR


def is_loopback(host: str) -> bool:
    """True for an address only this machine can reach (``127.0.0.1``, ``::1``, ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class TrainerSettings(ServiceSettings):
    """Where demonstrations and models live, where to listen, who may write, and where to publish models.

    ``--zenoh-connect ""`` turns Zenoh off: models are then only served over REST. The write token and the model
    signing key are read from files (never given on the command line); a trainer bound beyond loopback refuses to
    start without a token.
    """

    host: str = Field("127.0.0.1", description="address the HTTP server binds to")
    port: int = Field(8000, ge=1, le=65535, description="HTTP port")
    model_dir: Path | None = Field(None, description="model store directory (default: <data-dir>/models)")
    trainer_token_file: Path | None = Field(
        None, description="file holding the bearer token every write request needs (default: none, no check; "
                          "allowed on loopback only)"
    )
    model_signing_key_file: Path | None = Field(
        None, description="the Ed25519 private key (PEM) model bundles are signed with before they go on the bus"
    )
    insecure_unsigned_models: bool = Field(
        False, description="INSECURE, for local experiments: publish models unsigned when no signing key is given"
    )
    workers: int = Field(1, ge=1, le=32, description="worker processes fitting models in parallel")
    trainer_executor: str = Field(
        PROCESS_EXECUTOR, pattern=rf"^({PROCESS_EXECUTOR}|{DASK_EXECUTOR.pattern})$",
        description="where a job's model density fits run: 'process' (its worker process) or dask://HOST:PORT "
                    "(tasks on that Dask scheduler's cluster, whose workers have mimic installed)")
    max_pending_jobs: int = Field(32, ge=1, description="training jobs queued or running at once (more: 429)")
    keep_finished_jobs: int = Field(1000, ge=1, description="finished job records kept (the oldest are dropped)")
    max_body_bytes: int = Field(1 << 20, ge=1024, description="largest request body accepted (more: 413)")
    _token: SecretStr | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _locked_down(self):
        if self.trainer_token_file is None and not is_loopback(self.host):
            raise ValueError(f"the trainer would listen on {self.host}, beyond loopback, with no write token: set "
                             "MIMIC_TRAINER_TOKEN_FILE (make one with `mimic secrets --out DIR`)")
        if self.zenoh_connect and self.model_signing_key_file is None and not self.insecure_unsigned_models:
            raise ValueError("no model signing key: set MIMIC_MODEL_SIGNING_KEY_FILE (made by `mimic secrets`), or "
                             "MIMIC_INSECURE_UNSIGNED_MODELS=1 to publish unsigned models for a local experiment")
        for secret in (self.trainer_token_file, self.model_signing_key_file):
            if secret is not None:
                require_private(secret)  # as ssh: a secret others may read is refused
        if self.trainer_token_file is not None:
            token = self.trainer_token_file.read_text().strip()
            if not token:
                raise ValueError(f"the trainer token file {self.trainer_token_file} is empty")
            self._token = SecretStr(token)
        return self

    @property
    def trainer_token(self) -> SecretStr | None:
        """The write token, read from its file at start-up."""
        return self._token

    @property
    def model_store_dir(self) -> Path:
        return self.model_dir if self.model_dir is not None else self.data_dir / "models"
