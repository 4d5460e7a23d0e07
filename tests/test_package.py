"""One import package: its layering, its defaults, and its wheel installed outside the checkout."""

from __future__ import annotations

import ast
import contextlib
import os
import signal
import subprocess
import sys
import sysconfig
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import sattn_client.types as wire

from sattn import defaults

ROOT = Path(__file__).resolve().parents[1]


def _imports(folder: Path) -> set[str]:
    """Every module a folder's files import (relative imports resolved within sattn)."""
    out = set()
    for f in folder.glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                out |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = f"sattn.{folder.name}" if node.level == 1 else "sattn"
                out.add(node.module if not node.level else f"{base}.{node.module or ''}")
    return out


def test_the_model_imports_nothing_of_the_service_or_the_sdk():
    bad = {m for m in _imports(ROOT / "model")
           if m.startswith(("sattn.service", "sattn_client", "sattn.cli"))}
    assert not bad


def test_the_product_uses_nothing_of_research_or_scripts():
    """research/ and scripts/ are not installed: no product module imports them or names them in
    its code (docstrings may)."""
    bad = []
    for folder in ("model", "service", "sattn", "clients/python/sattn_client"):
        for f in (ROOT / folder).rglob("*.py"):
            tree = ast.parse(f.read_text())
            docs = {id(n.body[0].value) for n in ast.walk(tree) if isinstance(
                n, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                and n.body and isinstance(n.body[0], ast.Expr)}
            for node in ast.walk(tree):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                         [node.module or ""] if isinstance(node, ast.ImportFrom) else
                         [node.value] if isinstance(node, ast.Constant)
                         and isinstance(node.value, str) and id(node) not in docs else [])
                bad += [(str(f.relative_to(ROOT)), n) for n in names
                        if n.split(".")[0] in ("research", "scripts")
                        or "research/" in n or "scripts/" in n]
    assert not bad


def test_the_service_imports_only_public_sdk_modules():
    private = {m for m in _imports(ROOT / "service")
               if m.startswith("sattn_client") and any(p.startswith("_") for p in m.split(".")[1:])}
    assert not private


def test_sessions_and_the_batcher_import_without_torch():
    code = ("import sys; sys.modules['torch'] = None; "
            "import sattn.service.session, sattn.service.batcher, sattn.service.core, "
            "sattn.service.settings, sattn.defaults; print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_the_sdk_states_the_same_time_grid_as_the_model():
    assert (wire.DT, wire.OBS_LEN, wire.HORIZON) == (
        defaults.STEP_S, defaults.OBS_LEN, defaults.PRED_LEN)


def test_the_cli_and_the_settings_take_their_defaults_from_one_place():
    from sattn.service.settings import Settings

    from sattn.cli import build_parser

    train = build_parser().parse_args(["train", "--fold", "eth"])
    assert (train.epochs, train.lr, train.batch) == (
        defaults.TrainArgs("", "").epochs, defaults.TrainArgs("", "").lr,
        defaults.TrainArgs("", "").batch)
    s = Settings()
    assert (s.session_ttl_s, s.max_agents, s.track_coast_s) == (
        defaults.SESSION_TTL_S, defaults.MAX_AGENTS, defaults.TRACK_COAST_S)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict[str, str]]]:
    """A fresh virtual environment outside the checkout with the two wheels installed (their
    dependencies come from this environment, through a path file)."""
    tmp = tmp_path_factory.mktemp("installed")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"),
                    str(ROOT), str(ROOT / "clients/python")], check=True, capture_output=True)
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = Path(sysconfig.get_path("purelib", vars={"base": str(venv),
                                                    "platbase": str(venv)}))
    (site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    subprocess.run([*pip, "--python", str(venv / "bin/python"), "install", "--no-deps",
                    "--no-index", *map(str, (tmp / "dist").glob("*.whl"))], check=True,
                   capture_output=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SATTN_", "PYTHON"))}
    yield venv, {**env, "HOME": str(tmp)}


def _sattn(installed: tuple[Path, dict[str, str]], *args: str) -> subprocess.CompletedProcess:
    venv, env = installed
    return subprocess.run([str(venv / "bin/sattn"), *args], capture_output=True, text=True,
                          cwd=venv.parent, env=env, timeout=300)


def test_the_wheel_imports_from_its_own_install(installed):
    venv, env = installed
    code = "import sattn, sattn.model, sattn.service, sattn_client; print(sattn.__file__)"
    r = subprocess.run([str(venv / "bin/python"), "-c", code], capture_output=True, text=True,
                       cwd=venv.parent, env=env)
    assert r.returncode == 0, r.stderr
    assert Path(r.stdout.strip()).is_relative_to(venv)


def test_the_installed_data_check_passes(installed):
    r = _sattn(installed, "data", "check")
    assert r.returncode == 0, r.stderr
    assert "82 files match" in r.stdout and "packaged copy" in r.stdout
    assert str(installed[0]) in r.stdout  # the installed copy, not the checkout's


def test_the_installed_evaluate_scores_hotel(installed):
    r = _sattn(installed, "evaluate", "--fold", "hotel", "--samples", "0")
    assert r.returncode == 0, r.stderr
    rows = {tuple(c.strip() for c in line.strip("|").split("|")[:2]): line
            for line in r.stdout.splitlines() if line.startswith("| hotel")}
    assert set(rows) == {("hotel", "social-attention"), ("hotel", "cv")}
    cv_ade = float(rows[("hotel", "cv")].split("|")[3])
    assert cv_ade == pytest.approx(0.323, abs=0.002)  # constant velocity on hotel's 1053 scored


def _serve(installed: tuple[Path, dict[str, str]], *flags: str) -> tuple[subprocess.Popen, int]:
    """`sattn serve` on free ports; the process and its REST port."""
    venv, env = installed
    proc = subprocess.Popen(
        [str(venv / "bin/sattn"), "serve", "--host", "127.0.0.1", "--http-port", "0",
         "--grpc-port", "0", *flags],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=venv.parent, env=env)
    assert proc.stdout is not None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if "REST :" in line:
            return proc, int(line.split("REST :")[1].split(",")[0])
    proc.kill()
    raise AssertionError("the server exited before serving")


def test_the_installed_server_becomes_ready_and_drains_on_sigterm(installed):
    proc, port = _serve(installed, "--drain-delay-s", "0", "--grace-s", "1")
    try:
        assert httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=10).status_code == 200
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        proc.kill()


def test_sigterm_ends_the_server_while_the_model_is_busy(installed):
    # A 300-pedestrian window keeps the model thread busy for far longer than the grace time:
    # the drain cannot wait for it, and the watchdog ends the process (exit status 1).
    proc, port = _serve(installed, "--drain-delay-s", "0", "--grace-s", "0.5",
                        "--max-agents", "300")
    window = {"agents": [{"id": str(i), "positions": [[i * 0.5, 0.0]] * 8} for i in range(300)]}

    def heavy() -> None:
        with contextlib.suppress(httpx.HTTPError):
            httpx.post(f"http://127.0.0.1:{port}/v1/predict", json=window, timeout=120)

    threading.Thread(target=heavy, daemon=True).start()
    try:
        time.sleep(2)
        assert proc.poll() is None
        start = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) in (0, 1)
        assert time.monotonic() - start < 0.5 + 2 * 0.5 + 5 + 3  # the watchdog's deadline
    finally:
        proc.kill()


def test_sigterm_while_the_model_loads_ends_the_server_at_once(installed, tmp_path: Path):
    # A container's PID 1 ignores SIGTERM unless it handles it, so the handler is installed
    # before the model loads, and a signal then ends the process at once (128 + 15), not by
    # the default action (-15, which a PID 1 would not take). The model is a FIFO nobody
    # writes, so the load is still waiting when the signal comes.
    fifo = tmp_path / "model.pt"
    os.mkfifo(fifo)
    venv, env = installed
    proc = subprocess.Popen(
        [str(venv / "bin/sattn"), "serve", "--host", "127.0.0.1", "--http-port", "0",
         "--grpc-port", "0", "--model", str(fifo)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=venv.parent, env=env)
    assert proc.stdout is not None
    try:
        seen = []
        for line in proc.stdout:
            seen.append(line)
            if f"loading {fifo}" in line:
                break
        assert seen and "loading" in seen[-1], "".join(seen)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 128 + signal.SIGTERM
        assert "while starting" in proc.stdout.read()
    finally:
        proc.kill()


def test_the_package_tree_is_folders_not_links():
    """pyproject.toml maps model/ and service/ into sattn; nothing in the checkout is a link."""
    skip = {".git", ".venv", "node_modules", "build", ".mypy_cache", ".ruff_cache"}
    links = []
    for top, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in skip]
        here = [Path(top, n) for n in dirs + files]
        links += [str(p.relative_to(ROOT)) for p in here if p.is_symlink()]
    assert links == []
    for module, folder in (("sattn.model", "model"), ("sattn.service", "service")):
        spec = __import__(module, fromlist=["_"]).__spec__
        assert Path(spec.origin).parent == ROOT / folder
