"""The README as a new user meets it: its commands and snippets run as printed, on a real server."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"^```(\w*)\n(.*?)^```", README, flags=re.M | re.S)


def _on(server, code: str) -> str:
    """A snippet pointed at the test server instead of the default ports."""
    host, port = server.url.removeprefix("http://").rsplit(":", 1)
    return (code.replace("localhost:8000", f"{host}:{port}")
            .replace("localhost:50051", server.target))


def test_the_readme_is_short_and_its_quickstart_is_two_commands():
    assert len(README.splitlines()) <= 250
    quick = README.split("## Quickstart", 1)[1].split("```", 2)[1]
    commands = [line.split("#")[0].strip() for line in quick.splitlines()]
    assert [c for c in commands if c] == ["./run serve", "./run test"]
    for name in ("run", "scripts/bootstrap.sh"):
        assert (ROOT / name).stat().st_mode & 0o111, f"{name} is not executable"


def test_no_readme_command_writes_over_a_file_of_the_checkout():
    written = re.findall(r"--(?:json|out|plot) (\S+)", README)
    assert written, "the README shows where the commands write"
    assert [w for w in written if (ROOT / w).exists()] == []


@pytest.mark.parametrize("n", [i for i, (lang, _) in enumerate(BLOCKS) if lang == "python"])
def test_each_python_snippet_runs_as_printed(server, n):
    code = _on(server, BLOCKS[n][1])
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip(), "the snippet prints what it got"


@pytest.mark.skipif(shutil.which("curl") is None, reason="curl is not installed")
def test_the_curl_calls_run_as_printed(server):
    code = next(c for _, c in BLOCKS if "curl -s localhost:8000/v1/predict" in c)
    r = subprocess.run(["bash", "-euo", "pipefail", "-c", _on(server, code)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count('"mean"') >= 2 and '"tracks"' in r.stdout


@pytest.mark.parametrize("page", ["README.md", "docs/service.md", "docs/sdk.md", "docs/model.md"])
def test_the_pages_links_lead_somewhere(page):
    path = ROOT / page
    links = re.findall(r"\]\(([^)#\s]+)", path.read_text())
    local = [link for link in links if not link.startswith(("http://", "https://"))]
    assert [link for link in local if not (path.parent / link).exists()] == []
