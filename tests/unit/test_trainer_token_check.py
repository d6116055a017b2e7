"""The trainer's 401 tells the caller which file holds the token to send, and never the token itself."""

from __future__ import annotations

import os
from types import SimpleNamespace

import pytest
from fastapi import HTTPException
from fastapi.security import HTTPAuthorizationCredentials

from services.trainer.deps import require_write_token
from services.trainer.settings import TrainerSettings


@pytest.fixture
def resources(tmp_path, monkeypatch):
    for key in [k for k in os.environ if k.startswith("MIMIC_")]:
        monkeypatch.delenv(key)
    token_file = tmp_path / "secrets" / "trainer.token"
    token_file.parent.mkdir()
    token_file.write_text("s3cret-t0ken\n")
    token_file.chmod(0o600)  # the trainer refuses a token others may read
    settings = TrainerSettings(trainer_token_file=token_file, zenoh_connect="", data_dir=tmp_path)
    return SimpleNamespace(settings=settings)


@pytest.mark.parametrize("sent", [None, "guess"])
def test_the_401_names_the_token_file_not_the_token(resources, sent):
    credentials = None if sent is None else HTTPAuthorizationCredentials(scheme="Bearer", credentials=sent)
    with pytest.raises(HTTPException) as refused:
        require_write_token(resources, credentials)
    assert refused.value.status_code == 401 and refused.value.headers == {"WWW-Authenticate": "Bearer"}
    detail = refused.value.detail
    assert str(resources.settings.trainer_token_file) in detail and "Authorization: Bearer" in detail
    assert "s3cret" not in detail


def test_the_token_passes(resources):
    require_write_token(resources, HTTPAuthorizationCredentials(scheme="Bearer", credentials="s3cret-t0ken"))
