"""The Docker build context (``docker compose build``: context ``.``, deploy/Dockerfile) holds the package and none
of the virtualenv, data, outputs, deployment secrets, private keys, .git or caches.

No Docker engine runs here, so the context is computed from .dockerignore the way Docker computes it: moby's
``ignorefile.ReadAll`` reads the lines, ``patternmatcher`` matches them (Go ``filepath.Match`` syntax plus ``**``,
``!`` exceptions, the last matching pattern wins, a path is out when it or a parent directory is) and
``archive.TarWithOptions`` walks the tree, skipping an excluded directory unless an exception could put back a path
inside it. The matcher is checked on the examples of Docker's own documentation first.
"""

from __future__ import annotations

import os
import posixpath
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILE = ROOT / "deploy" / "Dockerfile"

#: what must never reach the image: directories (and all below them) relative to the context
FORBIDDEN_DIRS = (".venv", "data", "out", "deploy/secrets", ".git", ".pytest_cache")
#: names that are caches or build output wherever they are
FORBIDDEN_NAMES = re.compile(r"(^|/)(__pycache__|[^/]*\.egg-info|\.pytest_cache)(/|$)|\.pyc$")
KEY_FILE = re.compile(r"\.(key|pem)$")
PRIVATE_KEY = b"PRIVATE KEY-----"


def read_dockerignore(text: str) -> list[str]:
    """The patterns of a .dockerignore, as moby's ``ignorefile.ReadAll`` returns them."""
    patterns = []
    for number, line in enumerate(text.splitlines()):
        if number == 0:
            line = line.removeprefix("\ufeff")
        if line.startswith("#"):
            continue
        line = line.strip()
        if not line:
            continue
        invert = line.startswith("!")
        if invert:
            line = line[1:].strip()
        if line:
            line = _clean(line)
            if len(line) > 1 and line.startswith("/"):
                line = line[1:]
        patterns.append("!" + line if invert else line)
    return patterns


def _clean(path: str) -> str:
    """Go's ``filepath.Clean`` (posixpath.normpath keeps a leading ``//``, Go does not)."""
    cleaned = posixpath.normpath(path)
    return cleaned[1:] if cleaned.startswith("//") else cleaned


class Pattern:
    """One pattern of moby's ``patternmatcher``: compiled to a regular expression, or to a plain comparison when
    it has no wildcard (the exact, prefix and suffix shortcuts decide the match exactly as the Go code does)."""

    def __init__(self, pattern: str):
        self.exclusion = pattern.startswith("!")
        if self.exclusion:
            pattern = pattern[1:]
            if not pattern:
                raise ValueError('illegal exclusion pattern: "!"')
        self.cleaned = _clean(pattern)
        self.kind, self.regex = self._compile(self.cleaned)

    @staticmethod
    def _compile(pattern: str) -> tuple[str, re.Pattern | None]:
        regex, kind, i, n = "^", "exact", 0, len(pattern)
        index = 0
        while i < n:
            ch = pattern[i]
            i += 1
            if ch == "*":
                if i < n and pattern[i] == "*":
                    i += 1
                    if i < n and pattern[i] == "/":
                        i += 1
                    if i == n:  # "**" at the end: everything below
                        if kind == "exact":
                            kind = "prefix"
                        else:
                            regex += ".*"
                            kind = "regexp"
                    else:
                        regex += "(.*/)?"
                        kind = "regexp"
                    if index == 0:
                        kind = "suffix"
                else:
                    regex += "[^/]*"
                    kind = "regexp"
            elif ch == "?":
                regex += "[^/]"
                kind = "regexp"
            elif ch in ".+()|{}$":
                regex += "\\" + ch
            elif ch == "\\":
                if i < n:
                    regex += "\\" + pattern[i]
                    i += 1
                    kind = "regexp"
                else:
                    regex += "\\\\"
            elif ch in "[]":
                regex += ch
                kind = "regexp"
            else:
                regex += ch
            index += 1
        return kind, (re.compile(regex + r"\Z") if kind == "regexp" else None)

    def match(self, path: str) -> bool:
        if self.kind == "exact":
            return path == self.cleaned
        if self.kind == "prefix":
            return path.startswith(self.cleaned[:-2])
        if self.kind == "suffix":
            suffix = self.cleaned[2:]
            return path.endswith(suffix) or (suffix.startswith("/") and path == suffix[1:])
        return self.regex.match(path) is not None


class PatternMatcher:
    def __init__(self, patterns: list[str]):
        self.patterns = [Pattern(p.strip()) for p in patterns if p.strip()]
        self.exclusions = any(p.exclusion for p in self.patterns)

    def matches_or_parent_matches(self, path: str) -> bool:
        """True when ``path`` (relative, with /) is excluded: the last pattern matching it or a parent wins."""
        matched = False
        parent = posixpath.dirname(path) or "."
        parent_dirs = parent.split("/")
        for pattern in self.patterns:
            if pattern.exclusion != matched:
                continue
            hit = pattern.match(path)
            if not hit and parent != ".":
                hit = any(pattern.match("/".join(parent_dirs[:i + 1])) for i in range(len(parent_dirs)))
            if hit:
                matched = not pattern.exclusion
        return matched


def build_context(root: Path) -> set[str]:
    """Every path (relative, with /) Docker sends as the build context of ``root``, walking it as
    ``archive.TarWithOptions`` does."""
    ignore = root / ".dockerignore"
    matcher = PatternMatcher(read_dockerignore(ignore.read_text()) if ignore.is_file() else [])
    sent: set[str] = set()
    for directory, dirnames, filenames in os.walk(root):
        base = Path(directory).relative_to(root).as_posix()
        for name in sorted(dirnames):
            rel = name if base == "." else f"{base}/{name}"
            if matcher.matches_or_parent_matches(rel):
                # an exception such as !dir/file keeps the walk inside an excluded directory
                if not any(p.exclusion and (p.cleaned + "/").startswith(rel + "/") for p in matcher.patterns):
                    dirnames.remove(name)
                continue
            sent.add(rel)
        for name in filenames:
            rel = name if base == "." else f"{base}/{name}"
            if not matcher.matches_or_parent_matches(rel):
                sent.add(rel)
    return sent


def _context_of(tmp_path: Path, dockerignore: str, files: list[str]) -> set[str]:
    (tmp_path / ".dockerignore").write_text(dockerignore)
    for name in files:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("x")
    return {p for p in build_context(tmp_path) if not (tmp_path / p).is_dir()} - {".dockerignore"}


# -- the matcher against the examples of Docker's documentation ("Dockerignore files")


def test_docker_documentation_examples(tmp_path):
    files = ["temp.txt", "tempa", "temp12", "somedir/temporary.txt", "somedir/temp/x", "somedir/subdir/temporary.txt",
             "a.go", "pkg/b/c.go", "keep.txt"]
    context = _context_of(tmp_path, "# comment\n*/temp*\n*/*/temp*\ntemp?\n**/*.go\n", files)
    assert context == {"temp.txt", "temp12", "keep.txt"}


def test_exceptions_and_the_last_matching_line_wins(tmp_path):
    files = ["README.md", "README-secret.md", "README-public.md", "CHANGES.md", "main.py"]
    context = _context_of(tmp_path, "*.md\n!README*.md\nREADME-secret.md\n", files)
    assert context == {"README.md", "README-public.md", "main.py"}
    context = _context_of(tmp_path, "*.md\nREADME-secret.md\n!README*.md\n", files)
    assert context == {"README.md", "README-secret.md", "README-public.md", "main.py"}


def test_a_directory_takes_its_contents_and_an_exception_reaches_inside(tmp_path):
    files = ["docs/a.md", "docs/keep/b.md", "docs/keep/c.md", "src/x.py", "foo/bar/y"]
    context = _context_of(tmp_path, "docs\n!docs/keep/b.md\n/foo/bar\n", files)
    assert context == {"docs/keep/b.md", "src/x.py"}


def test_double_star_anywhere_and_at_the_end(tmp_path):
    files = ["k.key", "a/k.key", "a/b/c/k.key", "a/b/keep", "x/y/z", "x.key.txt"]
    context = _context_of(tmp_path, "**/*.key\nx/**\n", files)
    assert context == {"a/b/keep", "x.key.txt"}


# -- the project's .dockerignore


def _dockerfile_sources() -> list[str]:
    """The context paths deploy/Dockerfile COPYs."""
    sources = []
    for line in DOCKERFILE.read_text().splitlines():
        if line.split(" ", 1)[0].upper() in ("COPY", "ADD"):
            sources += [w for w in shlex.split(line)[1:-1] if not w.startswith("--")]
    return sources


def _forbidden(path: str) -> bool:
    return (any(path == d or path.startswith(d + "/") for d in FORBIDDEN_DIRS)
            or FORBIDDEN_NAMES.search(path) is not None or KEY_FILE.search(path) is not None)


def _check(root: Path, context: set[str]) -> None:
    leaked = sorted(p for p in context if _forbidden(p))
    assert not leaked, f"the build context holds {leaked[:10]}"
    keys = sorted(p for p in context if (root / p).is_file() and PRIVATE_KEY in (root / p).read_bytes())
    assert not keys, f"the build context holds private keys {keys}"
    for source in _dockerfile_sources():
        assert source in context, f"deploy/Dockerfile copies {source}, which the build context does not hold"


def test_the_build_context_of_this_tree():
    """The checkout as it is (in CI: with the .venv .ci/run made, .git and the caches of this run)."""
    _check(ROOT, build_context(ROOT))


def _tracked_files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: no list of the tracked files")
    return [name for name in out.decode().split("\0") if name and (ROOT / name).is_file()]


def test_a_copy_with_a_virtualenv_data_and_secrets_sends_only_the_package(tmp_path):
    tracked = _tracked_files()
    for name in tracked + [".dockerignore"]:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(ROOT / name, tmp_path / name)
    key = b"-----BEGIN PRIVATE KEY-----\nMC4CAQAwBQYDK2VwBCIEIA==\n-----END PRIVATE KEY-----\n"
    fakes = {
        ".venv/pyvenv.cfg": b"home = /usr/bin\n",
        ".venv/lib/python3.11/site-packages/numpy/__init__.py": b"",
        "data/demos/hex1/demo-0000.mcap": b"\x89MCAP0\r\n",
        "data/models/m1/model.json": b"{}",
        "out/trajectories.png": b"\x89PNG",
        "deploy/secrets/ca.key": key,
        "deploy/secrets/tls/router.key": key,
        "deploy/secrets/tls/ca.pem": b"-----BEGIN CERTIFICATE-----\n",
        "deploy/secrets/model-signing.key": key,
        "deploy/secrets/trainer.token": b"t0ken\n",
        "deploy/secrets/plant.credentials": b"plant:secret\n",
        ".git/HEAD": b"ref: refs/heads/main\n",
        ".pytest_cache/v/cache/lastfailed": b"{}",
        "mimic.egg-info/PKG-INFO": b"Name: mimic\n",
        "services/__pycache__/cli.cpython-311.pyc": b"\0",
        "services/trainer/stray.pem": key,
        "shared/left-behind.key": key,
        "ca.key": key,
    }
    for name, content in fakes.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(content)
    context = build_context(tmp_path)
    _check(tmp_path, context)
    package = {name for name in tracked if name == "pyproject.toml" or name.startswith(("shared/", "services/"))}
    files = {p for p in context if (tmp_path / p).is_file()}
    assert files - {".dockerignore"} == package, "the context should be exactly the tracked package files"
