"""Every test reads the ETH/UCY copy packaged in sattn unless it names another root. Torch runs
one thread in the test process: its servers' model thread and the tests' own computations would
otherwise oversubscribe the cores (a 2.5 s test took 38 to 73 s with two threads on a busy
2-core machine)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from sattn.model.data import DataRoot, packaged_dir
from sattn.model.download import expected_files

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _packaged_data(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SATTN_DATA", raising=False)


@pytest.fixture(scope="session")
def standard_copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The packaged copy unpacked into the standard 82-file layout (about 17 MB, read-only use)."""
    root = tmp_path_factory.mktemp("standard") / "eth_ucy"
    packaged = DataRoot.open(packaged_dir())
    for rel in expected_files():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(packaged.read_bytes(rel))
    for name in ("SHA256SUMS", "PROVENANCE.md"):
        (root / name).write_bytes((packaged.path / name).read_bytes())
    return root
