"""Fetch the molecules the `rmsd` package's tests use (its sdist's tests/resources; the wheel
installed by requirements-dev.txt does not ship them) for tests/test_reorder.py.

`pip download` gets the pinned sdist from the package index, its SHA-256 is checked, and
the XYZ and PDB files under tests/resources are unpacked into the destination (default
`.cache/rmsd-1.7.0` in the repository; `python scripts/fetch_rmsd_resources.py [DEST]`).
A destination already holding them is left as it is.
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

VERSION = "1.7.0"
SHA256 = "550cfe9a7a28b6db4244911c300f18c7b57399609c7601c7495909dc9657217d"
DEFAULT = Path(__file__).resolve().parents[1] / ".cache" / f"rmsd-{VERSION}"
_PREFIX = f"rmsd-{VERSION}/tests/resources/"
_DONE = ".complete"


def fetch(dest: Path = DEFAULT) -> Path:
    """The folder holding the resources (``dest``), fetched if not there yet."""
    dest = Path(dest)
    if (dest / _DONE).exists():
        return dest
    with tempfile.TemporaryDirectory() as tmp:
        pip = [sys.executable, "-m", "pip", "download", "-q", "--no-deps"]
        subprocess.run([*pip, "--no-binary", ":all:", "-d", tmp, f"rmsd=={VERSION}"], check=True)
        sdist = Path(tmp) / f"rmsd-{VERSION}.tar.gz"
        digest = hashlib.sha256(sdist.read_bytes()).hexdigest()
        if digest != SHA256:
            raise RuntimeError(f"{sdist.name}: SHA-256 {digest}, expected {SHA256}")
        with tarfile.open(sdist) as tar:
            for member in tar.getmembers():
                name = member.name
                if not (member.isfile() and name.startswith(_PREFIX)):
                    continue
                if not name.endswith((".xyz", ".pdb")) or ".." in name.split("/"):
                    continue
                out = dest / name[len(_PREFIX) :]
                out.parent.mkdir(parents=True, exist_ok=True)
                source = tar.extractfile(member)
                assert source is not None  # a regular file
                out.write_bytes(source.read())
    (dest / _DONE).write_text(f"rmsd {VERSION} sdist {SHA256}\n")
    return dest


if __name__ == "__main__":
    print(fetch(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT))
