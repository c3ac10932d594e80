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


def code_commit() -> str:
    """The git commit of the bcp-jax tree this code runs from: ``$BCP_COMMIT`` if set (a copied tree
    without ``.git``), else ``git rev-parse HEAD`` beside this package (with ``+dirty`` when the
    tracked files differ from it), else ``"unknown"`` (an installed wheel)."""
    import subprocess

    if os.environ.get("BCP_COMMIT"):
        return os.environ["BCP_COMMIT"]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        head = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def provenance(argv: list[str] | None = None) -> dict:
    """Where a result came from, recorded as data in every result file: the accelerator (or CPU)
    model, the UTC date and time, the code commit, the command line and the library versions."""
    import sys
    import time

    argv = list(sys.argv if argv is None else argv)
    return {"device": jax.devices()[0].device_kind, "device_count": jax.device_count(),
            "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "commit": code_commit(),
            "command": " ".join([os.path.basename(argv[0]), *argv[1:]]) if argv else "", "versions": versions()}
