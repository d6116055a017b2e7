"""LPDensity in a fresh process: fitting prints nothing on stdout (a solver banner would corrupt ``--json``)."""

import subprocess
import sys


def test_fitting_prints_nothing_on_stdout():
    """HiGHS stays silent through its own options (its banner would corrupt ``--json`` output): checked in a
    fresh process, where the first solver is constructed."""
    script = (
        "import numpy as np\n"
        "from shared.density import LPDensity\n"
        "Y = np.random.default_rng(0).normal(size=(300, 1))\n"
        "for solver in ('dense', 'colgen'):\n"
        "    LPDensity(bandwidth=0.3, solver=solver).fit(Y)\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr.decode()
    assert result.stdout == b""
