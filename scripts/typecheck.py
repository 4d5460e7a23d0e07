"""mypy over the import packages `sattn` and `sattn_client`.

pyproject.toml maps folders into `sattn` (model/ is sattn.model, service/ is sattn.service); mypy
names a module by its folder and knows no package-dir, so the sources are handed to it by the names
Python imports them by."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

from mypy import build
from mypy.errors import CompileError
from mypy.main import process_options
from mypy.modulefinder import BuildSource

ROOT = Path(__file__).resolve().parents[1]


def package_sources() -> list[BuildSource]:
    """Every .py file of the packages pyproject.toml installs, under its import name."""
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {pkg: ROOT / folder for pkg, folder in setup["package-dir"].items()}
    folders["sattn_client"] = ROOT / "clients" / "python" / "sattn_client"
    sources = []
    for pkg, folder in folders.items():
        for path in sorted(folder.rglob("*.py")):
            if path.with_suffix(".pyi").exists():
                path = path.with_suffix(".pyi")  # generated code: its stubs are its types
            parts = [*pkg.split("."), *path.relative_to(folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            name = ".".join(parts)
            if len(path.relative_to(folder).parts) > 1 and ".".join(parts[:2]) in folders:
                continue  # a mapped package's folder seen again from its parent's
            sources.append(BuildSource(str(path.relative_to(ROOT)), name))
    return sources


def main() -> int:
    # (a target is required: "-c pass" is one; the sources below replace it)
    _, options = process_options(["--config-file", str(ROOT / "pyproject.toml"), "-c", "pass"])
    try:
        result = build.build(package_sources(), options)
    except CompileError as e:
        print("\n".join(e.messages))
        return 2
    for line in result.errors:
        print(line)
    n = len({e.split(":")[0] for e in result.errors})
    print(f"Found errors in {n} files" if result.errors else "Success: no issues found")
    return 1 if result.errors else 0


if __name__ == "__main__":
    sys.exit(main())
