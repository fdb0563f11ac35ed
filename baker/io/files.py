"""Atomic file writing and input hashing."""

import contextlib
import hashlib
import os
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    The temporary name keeps the final extension (``.normal.tmp-123.png``) so writers that choose the
    format from the extension (OpenImageIO, trimesh) still work. A failed block removes the temporary
    file, so a failed job never leaves a half-written output.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_bytes_atomic(path, data: bytes):
    """Write ``data`` to ``path`` atomically (temporary name, then rename)."""
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def sha256_file(path) -> str:
    """Hex sha256 of a file's bytes (streamed)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
