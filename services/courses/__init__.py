"""Course files: the courses shipped with mimic (the TOML files beside this module) and any course file by path.

    from services.courses import load_course, shipped_courses
    course = load_course("default")            # a shipped course by name, or a path to a TOML file
    course_text("default")                     # its TOML text (what a process that cannot read the file needs)
    shipped_courses()                          # ['default', 'long', 'mirrored']
    shipped_course("default")                  # the shipped course of that name, None for any other name
    resolve_course("my.toml")                  # the name a command passes on: '/abs/path/my.toml' (or 'default')
    default_names("my.toml")                   # the names of a service's own course: {'my.toml', '/abs/path/my.toml'}

The file format and its validation are ``shared.course.Course``'s (``Course.from_toml``).
"""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path

from shared.course import Course
from shared.gait import GaitParams


def shipped_courses() -> list[str]:
    """Names of the courses that ship with the package."""
    folder = resources.files("services.courses")
    return sorted(entry.name[: -len(".toml")] for entry in folder.iterdir() if entry.name.endswith(".toml"))


def course_text(path_or_name: str | Path) -> str:
    """The TOML text of a course file path or of a shipped course's name; ValueError when neither exists."""
    path = Path(path_or_name)
    if _is_file_name(path):
        if not path.is_file():
            raise ValueError(f"course file {str(path)!r} does not exist")
        return path.read_text()
    name = str(path_or_name)
    if name not in shipped_courses():
        raise ValueError(f"unknown course {name!r}; expected a .toml path or one of {shipped_courses()}")
    return resources.files("services.courses").joinpath(f"{name}.toml").read_text()


def load_course(path_or_name: str | Path, gait: GaitParams = GaitParams()) -> Course:
    """Course from a TOML file path or the name of a shipped course; ValueError when neither exists."""
    return Course.from_toml(course_text(path_or_name), f"course {str(path_or_name)!r}", gait)


@functools.cache
def shipped_course(name: str) -> Course | None:
    """The shipped course of that name, None for any other name (a course file named by a reset event need not
    exist where its messages are recorded or shown); loaded once per name."""
    return load_course(name) if name in shipped_courses() else None


def resolve_course(path_or_name: str | Path) -> str:
    """The name under which a command hands a course to the services: a shipped course's name as it is, a course
    file's absolute path (the services run in other directories, and the recordings should name the file the same
    whatever the directory the command ran in); ValueError when it names neither, or the file is no course."""
    load_course(path_or_name)
    path = Path(path_or_name)
    return str(path.resolve()) if _is_file_name(path) else str(path_or_name)


def _is_file_name(path: Path) -> bool:
    """Whether ``load_course`` reads ``path`` as a file rather than a shipped course's name."""
    return path.suffix == ".toml" or path.exists()



@functools.cache
def default_names(course: str) -> frozenset[str]:
    """The names a service answers to for the course it was started with (``MIMIC_COURSE``): as it was given and,
    for a course file, its absolute path (``resolve_course``: what the commands send). Only the service's own
    setting is resolved; a path that arrives over the bus is never opened."""
    path = Path(course)
    return frozenset({course, str(path.resolve())} if _is_file_name(path) else {course})
