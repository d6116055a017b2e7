"""``python -m services.X --help`` reads as a command's help: the command as it is run, plain value types (no
pydantic ``{Path,null}``), and each flag's default said once."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

SERVICES = ("router", "plant", "teleop", "logger", "trainer", "policy", "view")


@pytest.fixture(scope="module")
def helps() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MIMIC_")} | {"COLUMNS": "120"}
    running = {name: subprocess.Popen([sys.executable, "-m", f"services.{name}", "--help"], env=env, text=True,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE) for name in SERVICES}
    out = {}
    for name, process in running.items():
        stdout, stderr = process.communicate(timeout=120)
        assert process.returncode == 0, f"services.{name} --help failed: {stderr}"
        out[name] = stdout
    return out


def _options(text: str) -> dict[str, str]:
    """Flag -> its help text, from the ``options:`` section."""
    section = text.split("\noptions:\n", 1)[1].split("\n\n", 1)[0]
    entries = re.split(r"\n(?=  -)", section.strip("\n"))
    return {entry.split()[0].rstrip(","): " ".join(entry.split()) for entry in entries}


@pytest.mark.parametrize("name", SERVICES)
def test_usage_names_the_command_as_run(helps, name):
    assert helps[name].startswith(f"usage: python -m services.{name} ")
    assert "__main__" not in helps[name]


@pytest.mark.parametrize("name", SERVICES)
def test_types_are_plain_words(helps, name):
    text = helps[name]
    assert not re.search(r"\{[^}]*null[^}]*\}", text), "pydantic's {Type,null} metavar"
    assert "null" not in text
    metavars = re.findall(r"\[--[a-z-]+ ([^\]|]+)\]", text.split("\n\n", 1)[0])
    assert metavars and all(re.fullmatch(r"[A-Z]+(,[A-Z]+)*", m) for m in metavars), metavars


@pytest.mark.parametrize("name", SERVICES)
def test_each_default_is_said_once(helps, name):
    options = _options(helps[name])
    assert "--robot" in options and "--data-dir" in options
    for flag, text in options.items():
        if flag == "-h":
            continue
        assert text.count("(default") == 1, f"{flag}: {text}"


def test_a_description_that_names_its_own_default_keeps_it(helps):
    assert "drive with this model only (default: the newest one)" in _options(helps["policy"])["--model-id"]
    assert "(default: <data-dir>/models)" in _options(helps["trainer"])["--model-dir"]
    assert "(default: 0.002,0.002,0.01)" in _options(helps["plant"])["--mocap-noise"]
    assert "(default: off)" in _options(helps["plant"])["--occlude-overhead"]
