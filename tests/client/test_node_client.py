"""A gRPC client in another language against a real server: Node's @grpc/grpc-js, the proto
loaded as it ships, with the options deploy/README.md gives such clients (tests/client/node;
`.ci/run` installs its packages with `npm ci`). Windows, a session by its metadata, a
bidirectional stream a frame at a time with a bad frame in it, and errors in the rich model."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NODE_DIR = Path(__file__).parent / "node"
NODE = shutil.which("node")
pytestmark = pytest.mark.skipif(
    NODE is None or not (NODE_DIR / "node_modules" / "@grpc" / "grpc-js").is_dir(),
    reason="node or its packages missing (cd tests/client/node && npm ci; .ci/run does)")


def test_a_node_grpc_client_predicts_streams_and_reads_rich_errors(server):
    assert NODE is not None
    done = subprocess.run([NODE, "client.js", server.target, str(ROOT / "proto")], cwd=NODE_DIR,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)

    p = seen["predict"]
    assert p["agents"] == ["p0", "p1", "p2"] and p["points"] == 12
    assert p["samples"] == 2 and p["modes"] == 3 and 0 < p["mode_p"] <= 1
    assert p["attention"] == ["p1", "p2"]  # its neighbours, by id

    assert seen["create"]["session_id"] == "node-client-1" and seen["create"]["steps"] == 0
    s = seen["stream"]
    assert s["error"] is None and s["n"] == 11  # one update per frame, the bad one included
    assert s["steps"][:10] == [1, 1, 1, 1, 2, 2, 2, 2, 3, 3]  # 10 Hz frames, 0.4 s steps
    assert s["agents"] == ["a", "b"]
    assert s["last_error"]["code"] == "INVALID_ARGUMENT"
    assert s["last_error"]["field"] == "detections[0].x"
    assert s["steps"][10] == 3  # the refused frame left the session as it was
    assert seen["push"] == {"steps": 3, "session_id": "node-client-1"}
    assert seen["get"]["steps"] == 3 and [t["id"] for t in seen["get"]["tracks"]] == ["a", "b"]

    # errors: the status code, and the field at fault from google.rpc.BadRequest
    assert seen["not_found"]["code"] == 5 and seen["not_found"]["bad_fields"] == ["session_id"]
    assert seen["bad_window"]["code"] == 3
    assert seen["bad_window"]["bad_fields"] == ["agents[0].positions"]
    assert seen["deleted"] == {}
