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


@pytest.fixture(scope="session")
def default_course():
    """The default course, loaded once per session."""
    return load_course("default")


@pytest.fixture(scope="module")
def course(default_course):
    """The default course (a module may define its own)."""
    return default_course


@pytest.fixture(scope="session")
def default_demos(default_course):
    """Three expert demonstrations of the default course (seed 0), made once per session."""
    return offline.expert_demonstrations(default_course, n=3, seed=0)


@pytest.fixture(scope="module")
def demos(course, request):
    """Three expert demonstrations of ``course`` (seed 0); the default course's are ``default_demos``."""
    if course is request.getfixturevalue("default_course"):
        return request.getfixturevalue("default_demos")
    return offline.expert_demonstrations(course, n=3, seed=0)


@pytest.fixture(scope="session")
def default_policies(default_demos):
    """The policies ``offline.train`` fits on ``default_demos`` (the trainer's default preset), fitted once per
    session: read-only for the tests, which share them across modules."""
    return offline.train(default_demos.pairs)
