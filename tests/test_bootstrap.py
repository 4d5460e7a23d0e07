"""The Quickstart's bootstrap: a second run finds everything made and starts at once."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)


@pytest.mark.skipif(not (VENV / ".stamp-project[dev]").exists(),
                    reason="this environment was not made by scripts/bootstrap.sh")
def test_a_second_bootstrap_installs_nothing():
    assert VENV == ROOT / ".venv"
    r = subprocess.run([str(ROOT / "scripts/bootstrap.sh"), "test"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stderr == "" and r.stdout == ""  # each step says what it installs: nothing here


def test_bootstrap_refuses_what_it_does_not_know():
    r = subprocess.run([str(ROOT / "scripts/bootstrap.sh"), "deploy"], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 2 and "usage" in r.stderr
