"""The wheel a pip user installs holds everything bcp-jax runs on: every module, the base policies,
the trained heads, the environments' MJCF files and the default configs, plus the two console
scripts.

The wheel is built offline (no build isolation: the venv's own setuptools, a dev dependency) from a
copy of the package's files in a temporary directory, so the work tree gets no build/ or
egg-info. About 10-20 s on 2 CPU cores, most of it copying and zipping the ~70 MB of assets.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# what a wheel is built from: the package sources, their data, and the files pyproject names
SOURCES = ("pyproject.toml", "README.md", "bcp_jax", "envs_mjx", "configs")
HEADS = ("act/hang_ring", "act/press_buttons", "act/put_in_basket", "flow/hang_ring", "flow/peg_insert",
         "flow/place_pad", "flow/press_buttons", "flow/put_in_basket", "flow/stack_blocks")
BUILD_SECONDS = 120


def _tree_files() -> list[str]:
    """The package files git knows (tracked, or new and not ignored) and that exist: what a clone has."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z", "--",
                              *SOURCES], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return sorted(name for name in set(out.decode().split("\0")) if name and (ROOT / name).is_file())


def _installed_path(name: str) -> str | None:
    """Where a tree file lands in the wheel (None: not installed)."""
    if name.startswith("configs/") and name.endswith((".toml", ".py")):
        return "bcp_jax/" + name  # the package bcp_jax.configs is configs/
    if name.startswith(("bcp_jax/", "envs_mjx/")) and (name.endswith(".py") or name.startswith(
            ("bcp_jax/assets/", "envs_mjx/assets/"))):
        return name
    return None


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    try:
        import setuptools
    except ImportError:
        pytest.fail("setuptools is missing: pip install -e '.[dev]'")
    if int(setuptools.__version__.split(".")[0]) < 77:
        pytest.fail(f"setuptools {setuptools.__version__} cannot read pyproject.toml (77+ needed): "
                    "pip install -e '.[dev]'")
    source = tmp_path_factory.mktemp("source")
    for name in _tree_files():
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, source / name)
    dist = tmp_path_factory.mktemp("dist")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                            "--no-index", "-q", "-w", str(dist), str(source)],
                           capture_output=True, text=True, timeout=BUILD_SECONDS)
    assert build.returncode == 0, build.stderr[-3000:]
    (path,) = dist.glob("bcp_jax-*.whl")
    with zipfile.ZipFile(path) as archive:
        yield archive


def test_every_module_and_data_file_is_in_the_wheel_unchanged(wheel):
    names = set(wheel.namelist())
    expected = {(_installed_path(name), name) for name in _tree_files() if _installed_path(name)}
    missing = sorted(installed for installed, _ in expected if installed not in names)
    assert not missing, f"not in the wheel (add its package to pyproject.toml): {missing[:10]}"
    changed = [installed for installed, name in expected
               if _sha256(wheel.read(installed)) != _sha256((ROOT / name).read_bytes())]
    assert not changed, changed


def test_bases_heads_envs_and_configs_are_inside(wheel):
    names = set(wheel.namelist())
    for base in ("flow", "act"):
        assert {f"bcp_jax/assets/base/{base}/manifest.json", f"bcp_jax/assets/base/{base}/policy.jaxexport"} <= names
    for head in HEADS:
        assert {f"bcp_jax/assets/heads/{head}/manifest.json", f"bcp_jax/assets/heads/{head}/params.npz"} <= names
    for task in ("hang_ring", "peg_insert", "place_pad", "press_buttons", "put_in_basket", "stack_blocks"):
        assert f"envs_mjx/assets/{task}.xml" in names
    assert "envs_mjx/assets/gantry_robot.xml" in names
    for config in ("default.toml", "cpu.toml", "base.toml", "ablations/softmax_head.toml"):
        assert f"bcp_jax/configs/{config}" in names


def test_console_scripts_run_the_cli_mains(wheel):
    (entry_points,) = [n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt")]
    text = wheel.read(entry_points).decode()
    assert "bcp-train = bcp_jax.cli.train:main" in text
    assert "bcp-eval = bcp_jax.cli.evaluate:main" in text
