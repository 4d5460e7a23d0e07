"""The examples run against a real server."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from sattn.model.data import data_dir

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(shutil.which("curl") is None, reason="curl is not installed")
def test_curl_window(server):
    r = subprocess.run(["bash", str(ROOT / "examples/curl_window.sh"), server.url],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    p = json.loads(r.stdout)
    assert [a["id"] for a in p["agents"]] == ["p1", "p2"]
    assert len(p["agents"][0]["mean"]) == 12 and len(p["agents"][0]["samples"]) == 2


def test_robot_stream_replays_a_real_scene(server):
    r = subprocess.run(
        [sys.executable, str(ROOT / "examples/robot_stream.py"), "--url",
         f"grpc://{server.target}", "--data", str(data_dir()), "--scene", "zara1",
         "--seconds", "10"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rows = [line.split() for line in r.stdout.splitlines()[1:]]
    scored = [row for row in rows if "waiting" not in " ".join(row)]
    assert len(rows) == 25 and len(scored) == 13  # 10 s of steps; errors from 4.8 s on
    ade = [float(row[2]) for row in scored]
    assert 0.05 < sum(ade) / len(ade) < 2.0  # metres: predictions that track real walkers
