"""Fetch the public ETH/UCY files (Social-GAN split) and check a copy's layout and checksums."""

from __future__ import annotations

import hashlib
import io
import os
import re
import sys
import urllib.request
import zipfile
from pathlib import Path

__all__ = ["DEFAULT_URL", "check_layout", "download", "expected_files"]

# Social-STGCNN's datasets/ folder at the commit named in the data's provenance note.
DEFAULT_URL = (
    "https://github.com/abduallahmohamed/Social-STGCNN/archive/"
    "333d3a57b4d2705e129b21aefefa09c79b2b9ae1.zip"
)
SUMS = Path(__file__).resolve().parent / "eth_ucy.sha256"


def expected_files() -> dict[str, str]:
    """Relative path -> sha256 of the 82 data files."""
    out = {}
    for line in SUMS.read_text().splitlines():
        digest, name = line.split(maxsplit=1)
        out[name.lstrip("*").removeprefix("./")] = digest
    return out


def check_layout(root: str | os.PathLike[str] | None) -> str:
    """Raise ValueError naming missing or altered files; else return a one-line summary."""
    from .data import data_dir

    base = data_dir(root)
    missing, altered = [], []
    for rel, digest in expected_files().items():
        f = base / rel
        if not f.is_file():
            missing.append(rel)
        elif hashlib.sha256(f.read_bytes()).hexdigest() != digest:
            altered.append(rel)
    if missing or altered:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[0]})")
        if altered:
            parts.append(f"{len(altered)} with a wrong checksum (e.g. {altered[0]})")
        raise ValueError(f"ETH/UCY copy at {base} is not the expected one: " + "; ".join(parts))
    return f"ok: {len(expected_files())} files match at {base}"


def download(dest: str | os.PathLike[str], url: str | None = None) -> None:
    """Download the zip (needs internet; this project's build machines have none) and unpack the
    fold folders and raw/ scene files into dest."""
    url = url or DEFAULT_URL
    print(f"downloading {url}", file=sys.stderr)
    with urllib.request.urlopen(url, timeout=60) as r:  # noqa: S310
        blob = r.read()
    wanted = set(expected_files())
    root = Path(dest)
    with zipfile.ZipFile(io.BytesIO(blob)) as z:
        for name in z.namelist():
            m = re.search(r"datasets/(.+\.txt)$", name)
            if not m:
                continue
            rel = m.group(1).replace("raw/all_data/", "raw/")
            if rel in wanted:
                (root / rel).parent.mkdir(parents=True, exist_ok=True)
                (root / rel).write_bytes(z.read(name))
    print(f"unpacked into {root}; set SATTN_DATA={root}", file=sys.stderr)
