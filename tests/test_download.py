"""The data command's layout check on the packaged copy, the standard layout and damaged copies,
and the packer that makes the packaged copy."""

from __future__ import annotations

import gzip
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from sattn.model.data import MANIFEST, packaged_dir
from sattn.model.download import check_layout, expected_files

from sattn.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_packaged_copy_passes_the_layout_check() -> None:
    assert check_layout(None).startswith("ok: 82 files match in the compact copy at ")
    assert len(expected_files()) == 82


def test_data_check_without_flags_checks_the_packaged_copy(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["data", "check"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ok: 82 files") and "(the packaged copy)" in out


def test_standard_layout_passes_and_missing_or_altered_files_are_named(
    standard_copy: Path, tmp_path: Path
) -> None:
    assert check_layout(standard_copy).startswith("ok: 82 files match in the standard layout")
    copy = tmp_path / "eth_ucy"
    shutil.copytree(standard_copy, copy)
    (copy / "zara1" / "test" / "crowds_zara01.txt").unlink()
    with (copy / "eth" / "test" / "biwi_eth.txt").open("a") as f:
        f.write("1\t2\t3\t4\n")
    with pytest.raises(ValueError, match=r"1 missing \(e\.g\. zara1/test/crowds_zara01\.txt\); "
                       r"1 with a wrong checksum \(e\.g\. eth/test/biwi_eth\.txt\)"):
        check_layout(copy)


def test_a_damaged_compact_copy_is_named(tmp_path: Path) -> None:
    copy = _damaged_compact_copy(tmp_path)
    with pytest.raises(ValueError, match=r"compact copy at .*: 1 missing \(e\.g\. zara1/test/"
                       r"crowds_zara01\.txt\); 2 with a wrong checksum \(e\.g\. eth/test/"
                       r"biwi_eth\.txt, in files/biwi_eth\.txt\.gz\)"):
        check_layout(copy)


def _damaged_compact_copy(tmp_path: Path) -> Path:
    """The packaged copy with one stored file's bytes flipped and one manifest entry gone."""
    copy = tmp_path / "eth_ucy"
    shutil.copytree(packaged_dir(), copy)
    stored = copy / "files" / "biwi_eth.txt.gz"  # eth/test/biwi_eth.txt and raw/biwi_eth.txt
    blob = bytearray(stored.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    stored.write_bytes(bytes(blob))
    manifest = (copy / MANIFEST).read_text()
    entry = '  "zara1/test/crowds_zara01.txt": "files/crowds_zara01.txt.gz",\n'
    assert entry in manifest
    (copy / MANIFEST).write_text(manifest.replace(entry, ""))
    return copy


def test_data_check_fails_on_a_damaged_copy_naming_what_is_wrong(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    copy = _damaged_compact_copy(tmp_path)
    why = ("is not the expected copy: 1 missing (e.g. zara1/test/crowds_zara01.txt); 2 with a "
           "wrong checksum (e.g. eth/test/biwi_eth.txt, in files/biwi_eth.txt.gz)")
    assert main(["data", "check", "--data", str(copy)]) == 2
    out, err = capsys.readouterr()
    assert out == ""  # no "ok"
    assert err == f"sattn: error: the ETH/UCY compact copy at {copy} (the given path) {why}\n"
    monkeypatch.setenv("SATTN_DATA", str(copy))
    assert main(["data", "check"]) == 2
    assert capsys.readouterr().err == (
        f"sattn: error: the ETH/UCY compact copy at {copy} ($SATTN_DATA) {why}\n")
    # the installed command: the process's exit status and its stderr
    monkeypatch.delenv("SATTN_DATA")
    r = subprocess.run([sys.executable, "-m", "sattn.cli", "data", "check", "--data", str(copy)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stdout == "" and why in r.stderr
    assert "Traceback" not in r.stderr


def test_data_check_fails_on_a_standard_copy_with_a_file_gone(
    standard_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / "eth_ucy"
    shutil.copytree(standard_copy, copy)
    (copy / "raw" / "students003.txt").unlink()
    (copy / "hotel" / "val").rename(copy / "hotel" / "validation")  # a whole folder misnamed
    assert main(["data", "check", "--data", str(copy)]) == 2
    out, err = capsys.readouterr()
    n = len([r for r in expected_files() if r.startswith("hotel/val/")]) + 1
    assert out == "" and err == (
        f"sattn: error: the ETH/UCY standard layout at {copy} (the given path) is not the "
        f"expected copy: {n} missing (e.g. hotel/val/biwi_eth_val.txt)\n")


@pytest.mark.parametrize("manifest, why", [
    ('{"files": {"eth/test/biwi_eth.txt": "files/bi', "not JSON: Unterminated string"),
    ('{"version": 1}', 'no "files" map'),
    ("[]", 'no "files" map'),
])
def test_data_check_names_a_damaged_manifest(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], manifest: str, why: str
) -> None:
    """(Before the fix: the JSON parser's message alone, naming no file, or a KeyError or
    TypeError traceback.)"""
    copy = tmp_path / "eth_ucy"
    shutil.copytree(packaged_dir(), copy)
    (copy / MANIFEST).write_text(manifest)
    assert main(["data", "check", "--data", str(copy)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith(f"sattn: error: {copy / MANIFEST} is damaged: not the manifest of a "
                          f"compact ETH/UCY copy ({why}")


def test_the_packer_remakes_the_packaged_copy_the_same_every_run(
    standard_copy: Path, tmp_path: Path
) -> None:
    outs = [tmp_path / "a", tmp_path / "b"]
    for out in outs:
        r = subprocess.run([sys.executable, str(ROOT / "research" / "data" / "pack_data.py"),
                            str(standard_copy), str(out)], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 0, r.stderr
        assert "16.73 MB in the listed files" in r.stdout
        assert check_layout(out).startswith("ok: 82 files match in the compact copy")
    a, b, packaged = outs[0], outs[1], packaged_dir()
    names = sorted(f.relative_to(a).as_posix() for f in a.rglob("*") if f.is_file())
    assert names == sorted(f.relative_to(packaged).as_posix()
                           for f in packaged.rglob("*") if f.is_file())
    assert len([n for n in names if n.startswith("files/")]) == 24
    for n in names:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n  # the same bytes every run
    for n in ("manifest.json", "SHA256SUMS"):
        assert (a / n).read_bytes() == (packaged / n).read_bytes(), n
    provenance = (a / "PROVENANCE.md").read_text()
    assert provenance.startswith("**This folder, `sattn/data/eth_ucy`, is a compact copy**")
    assert provenance.endswith((standard_copy / "PROVENANCE.md").read_text())
    for n in (n for n in names if n.startswith("files/")):
        # the same contents; the gzip bytes themselves may differ with another zlib
        assert gzip.decompress((a / n).read_bytes()) == gzip.decompress((packaged / n).read_bytes())
