"""The data command's layout check on the shared copy and on a damaged one."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from model.data import data_dir
from model.download import check_layout, expected_files


def test_shared_copy_passes_the_layout_check() -> None:
    assert check_layout(None).startswith("ok: 82 files")
    assert len(expected_files()) == 82


def test_missing_or_altered_files_are_named(tmp_path: Path) -> None:
    copy = tmp_path / "eth_ucy"
    shutil.copytree(data_dir(), copy)
    (copy / "zara1" / "test" / "crowds_zara01.txt").unlink()
    with (copy / "eth" / "test" / "biwi_eth.txt").open("a") as f:
        f.write("1\t2\t3\t4\n")
    with pytest.raises(ValueError, match="1 missing .*1 with a wrong checksum"):
        check_layout(copy)
