"""Unit tests start no process: one that does (a command-line tool, a subprocess) belongs under tests/integration."""

import os
import subprocess

import pytest


@pytest.fixture(autouse=True)
def no_processes(monkeypatch):
    """Starting a process from a unit test fails with the reason, so the fast tier stays in-process."""
    def refuse(*_args, **_kwargs):
        raise AssertionError("a unit test starts no process: move this test to tests/integration")

    monkeypatch.setattr(subprocess, "Popen", refuse)
    for name in ("fork", "posix_spawn", "posix_spawnp"):
        if hasattr(os, name):
            monkeypatch.setattr(os, name, refuse)
