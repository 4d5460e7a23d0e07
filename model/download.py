"""Fetch the public ETH/UCY files (Social-GAN split) and check a copy's layout and checksums."""

from __future__ import annotations

import hashlib
import importlib.resources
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
# The one list of the 82 files' sums: the packaged copy's, as the source data lists them.
SUMS = importlib.resources.files("sattn") / "data" / "eth_ucy" / "SHA256SUMS"


def expected_files() -> dict[str, str]:
    """Path in the standard layout -> sha256 of the uncompressed file, for the 82 data files."""
    out = {}
    for line in SUMS.read_text().splitlines():
        digest, name = line.split(maxsplit=1)
        out[name.lstrip("*").removeprefix("./")] = digest
    return out


def check_layout(root: str | os.PathLike[str] | None) -> str:
    """Check a copy of either layout (the given root, else $SATTN_DATA, else the packaged copy)
    file by file against SUMS: raise ValueError naming missing or altered files; else return a
    one-line summary."""
    from sattn.model.data import DataRoot

    base = DataRoot.open(root)
    missing, altered = [], []
    for rel, digest in expected_files().items():
        if not base.exists(rel):
            missing.append(rel)
            continue
        try:
            ok = hashlib.sha256(base.read_bytes(rel)).hexdigest() == digest
        except ValueError:
            ok = False
        if not ok:
            altered.append(rel if base.manifest is None else f"{rel}, in {base.manifest[rel]}")
    if missing or altered:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[0]})")
        if altered:
            parts.append(f"{len(altered)} with a wrong checksum (e.g. {altered[0]})")
        raise ValueError(f"the ETH/UCY {base} is not the expected copy: " + "; ".join(parts))
    return f"ok: {len(expected_files())} files match in the {base}"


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
