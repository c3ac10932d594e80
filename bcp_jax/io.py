"""File helpers shared by the base-policy, checkpoint and evaluation code.

Every file a run or an asset depends on is written atomically (a temporary file in the same
folder, fsynced, then renamed), so a process killed mid-write leaves the old file or the new one,
never half of one.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile

import jax
import numpy as np


def versions() -> dict[str, str]:
    """The library versions a result or an artifact was made with."""
    import flax
    import mujoco
    return {"jax": jax.__version__, "flax": flax.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__}


def atomic_write_bytes(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (readers never see a partial file)."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-" + os.path.basename(path))
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def atomic_write_json(path: str, obj) -> None:
    """``obj`` as indented, key-sorted JSON, written atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
