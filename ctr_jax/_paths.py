"""Output paths checked before any work is done."""

import tempfile
from pathlib import Path


def cannot_write(folder: Path) -> str | None:
    """Why no file can be created in `folder` (one phrase), or `None` if one can.
    Tried with a temporary file, so permissions, read-only file systems and full disks
    all show (a permission check alone passes for root)."""
    folder = Path(folder)
    if not folder.exists():
        return "does not exist"
    if not folder.is_dir():
        return "is a file, not a folder"
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".ctr-jax-write-test-"):
            pass
    except OSError as e:
        return f"cannot be written ({e.strerror or e})"
    return None
