"""A rule lives in one place: each constant and the angle wrap have one definition in services/ and shared/.

The test greps the source, so a second copy written later fails here rather than drifting from the first."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SOURCES = sorted(p for top in ("services", "shared") for p in (ROOT / top).rglob("*.py"))

#: what a definition looks like -> the one module allowed to hold it
ONE_HOME = {
    r"^\s*\w*(STATE_DIMS|POSE_DIMS)\s*=|=\s*RobotSpec\(": "shared/robot.py",   # what a robot's state is
    r"^\s*\w*HELP\w*\s*=\s*-1\b": "shared/gait.py",
    r"^\s*\w*OUTCOMES\s*=\s*(tuple)?\(": "shared/messages.py",
    r"""["']goal["'],\s*["']collision["'],\s*["']help["'],\s*["']timeout["']|GOAL,\s*\w+\.COLLISION,\s*\w+\.HELP,"""
    r"""\s*\w+\.TIMEOUT\b""": "shared/messages.py",
    r"^\s*\w*OUTCOME_COLUMNS\s*=": "shared/messages.py",
    r"\[A-Za-z0-9\]\[A-Za-z0-9_": "shared/keys.py",
    r"^\s*def _?(wrap|wrap_angle|wrap_dims|min_image|period_table)\b": "shared/periodic.py",
    r"(np\.pi|math\.pi)\)\s*%": "shared/periodic.py",                     # (x + π) % 2π
    r"np\.(mod|remainder)\([^)]*\b(period|box)": "shared/periodic.py",     # np.mod(x - low, period)
}
#: the numba kernels keep a compiled twin of min_image (tests/unit/test_periodic.py checks it equal)
COMPILED_TWINS = {"shared/filter/kernels.py"}
NEAREST_IMAGE = r"floor\([^)]*/\s*\w*period\w*(\[\w+\])?\s*\+\s*0\.5\)"


def _hits(pattern: str) -> list[str]:
    found = []
    for path in SOURCES:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(pattern, line):
                found.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    return found


@pytest.mark.parametrize("pattern", list(ONE_HOME))
def test_one_definition(pattern):
    home = ONE_HOME[pattern]
    hits = _hits(pattern)
    assert hits, f"{pattern!r} matches nothing: the definition left {home}, update this test"
    others = [hit for hit in hits if not hit.startswith(home + ":")]
    assert not others, f"a second copy of what {home} defines:\n" + "\n".join(others)


def test_nearest_image_only_in_the_periodic_module_and_its_compiled_twin():
    others = [hit for hit in _hits(NEAREST_IMAGE) if hit.split(":")[0] not in {"shared/periodic.py", *COMPILED_TWINS}]
    assert not others, "a nearest image written out again (use shared.periodic.min_image):\n" + "\n".join(others)
