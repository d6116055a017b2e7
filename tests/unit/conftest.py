"""Unit tests start no process: one that does (a command-line tool, a subprocess) belongs under tests/integration."""

import os
import subprocess

import pytest

from services.courses import load_course
from services.experiment import offline


@pytest.fixture(autouse=True)
def no_processes(monkeypatch):
    """Starting a process from a unit test fails with the reason, so the fast tier stays in-process."""
    def refuse(*_args, **_kwargs):
        raise AssertionError("a unit test starts no process: move this test to tests/integration")

    monkeypatch.setattr(subprocess, "Popen", refuse)
    for name in ("fork", "posix_spawn", "posix_spawnp"):
        if hasattr(os, name):
            monkeypatch.setattr(os, name, refuse)


@pytest.fixture(scope="module")
def course():
    """The default course (a module may define its own)."""
    return load_course("default")


@pytest.fixture(scope="module")
def demos(course):
    """Three expert demonstrations of ``course``."""
    return offline.expert_demonstrations(course, n=3, seed=0)
