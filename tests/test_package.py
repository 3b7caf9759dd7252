"""What importing the package sets up for the libraries it loads."""

from __future__ import annotations

import os
import subprocess
import sys


def _spincount_after_import(environment: dict[str, str]) -> str:
    script = "import ulc_teleop, os; print(os.environ['GOMP_SPINCOUNT'])"
    return subprocess.run([sys.executable, "-c", script], env=environment, capture_output=True, text=True, check=True).stdout.strip()


def test_openmp_threads_spin_briefly_unless_told_otherwise():
    environment = {k: v for k, v in os.environ.items() if k != "GOMP_SPINCOUNT"}
    assert _spincount_after_import(environment) == "1000"
    assert _spincount_after_import({**environment, "GOMP_SPINCOUNT": "300000"}) == "300000"
