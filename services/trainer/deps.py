"""Request dependencies: the app's long-lived resources and the write-token check."""

from __future__ import annotations

import hmac
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.trainer.jobs import JobManager
from services.trainer.publisher import ModelPublisher
from services.trainer.settings import TrainerSettings, is_loopback
from services.trainer.store import DemoCatalog, ModelStore


@dataclass
class Resources:
    """What the lifespan opens and every request shares."""

    settings: TrainerSettings
    store: ModelStore
    catalog: DemoCatalog
    jobs: JobManager
    publisher: ModelPublisher


def get_resources(request: Request) -> Resources:
    return request.app.state.resources


ResourcesDep = Annotated[Resources, Depends(get_resources)]

_bearer = HTTPBearer(auto_error=False, description="the token in the trainer's token file (--trainer-token-file, "
                                                   "MIMIC_TRAINER_TOKEN_FILE), when it was started with one")


def _check_token(resources: Resources, credentials: HTTPAuthorizationCredentials | None, what: str) -> None:
    """401 unless ``credentials`` carry the token; the answer names the file to read it from, never the token."""
    token = resources.settings.trainer_token
    if token is None:
        return
    if credentials is None or not hmac.compare_digest(
        credentials.credentials.encode(), token.get_secret_value().encode()
    ):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail=f"{what} need the header 'Authorization: Bearer <token>' with the token in "
                   f"{resources.settings.trainer_token_file} (the trainer's --trainer-token-file, "
                   "MIMIC_TRAINER_TOKEN_FILE)",
            headers={"WWW-Authenticate": "Bearer"},
        )


CredentialsDep = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]


def require_write_token(resources: ResourcesDep, credentials: CredentialsDep) -> None:
    """401 unless the request carries ``Authorization: Bearer <token>`` (when a token is set)."""
    _check_token(resources, credentials, "writes")


def require_token_beyond_loopback(resources: ResourcesDep, credentials: CredentialsDep) -> None:
    """A trainer reachable from other machines answers nobody without the token, reads included."""
    if not is_loopback(resources.settings.host):
        _check_token(resources, credentials, "requests to a trainer listening beyond loopback")
