"""bench/carry_parts.sh: a run archive too large for one device call travels in parts over several
calls; on the device the parts are kept between calls, the archive is joined only once every part
has come and its hash matches, and a newer split replaces an older one's parts. A partial or
mixed archive is never handed to the resume (exit 3, naming what is missing)."""
import os
import subprocess

import pytest

SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench", "carry_parts.sh")
PART_BYTES = 1000


def carry(cwd, *args, keep=None):
    env = dict(os.environ, PART_BYTES=str(PART_BYTES), CARRY_DIR=str(keep or cwd / "keep"))
    return subprocess.run(["bash", SCRIPT, *args], cwd=cwd, env=env, capture_output=True, text=True)


@pytest.fixture
def split_archive(tmp_path):
    """Here: a 2,500-byte archive split into three parts and its .sha256 under .gpucarry."""
    archive = tmp_path / "run.tar.gz"
    archive.write_bytes(os.urandom(2500))
    assert carry(tmp_path, "split", str(archive), "abl_x").returncode == 0
    return archive


def carried(here, device, names):
    """One device call: only `names` of here's .gpucarry arrive (what `carry` named); the device's
    .gpucarry keeps nothing else from earlier calls, so the parts must survive in CARRY_DIR."""
    (device / ".gpucarry").mkdir(parents=True, exist_ok=True)
    for stale in (device / ".gpucarry").iterdir():
        stale.unlink()
    for name in names:
        (device / ".gpucarry" / name).write_bytes((here / ".gpucarry" / name).read_bytes())


def test_split_writes_parts_and_hash(tmp_path, split_archive):
    names = sorted(os.listdir(tmp_path / ".gpucarry"))
    assert names == ["abl_x.tar.gz.part00", "abl_x.tar.gz.part01", "abl_x.tar.gz.part02", "abl_x.tar.gz.sha256"]
    assert (tmp_path / ".gpucarry" / "abl_x.tar.gz.sha256").read_text().split()[1] == "3"


def test_parts_over_two_calls_join_to_the_archive(tmp_path, split_archive):
    device = tmp_path / "device"
    carried(tmp_path, device, ["abl_x.tar.gz.sha256", "abl_x.tar.gz.part00"])
    first = carry(device, "join", "abl_x", keep=tmp_path / "keep")
    assert first.returncode == 3 and "part01" in first.stderr and "part02" in first.stderr
    assert not (device / ".gpucarry" / "abl_x.tar.gz").exists()  # nothing to resume from yet

    carried(tmp_path, device, ["abl_x.tar.gz.part01", "abl_x.tar.gz.part02"])
    second = carry(device, "join", "abl_x", keep=tmp_path / "keep")
    assert second.returncode == 0, second.stderr
    assert (device / ".gpucarry" / "abl_x.tar.gz").read_bytes() == split_archive.read_bytes()


def test_a_newer_split_replaces_older_parts(tmp_path, split_archive):
    device = tmp_path / "device"
    carried(tmp_path, device, ["abl_x.tar.gz.sha256", "abl_x.tar.gz.part00", "abl_x.tar.gz.part01"])
    assert carry(device, "join", "abl_x", keep=tmp_path / "keep").returncode == 3
    # a newer archive of the run (a later sitting), split again: its part02 must not join the old parts
    split_archive.write_bytes(os.urandom(2500))
    assert carry(tmp_path, "split", str(split_archive), "abl_x").returncode == 0
    carried(tmp_path, device, ["abl_x.tar.gz.sha256", "abl_x.tar.gz.part02"])
    result = carry(device, "join", "abl_x", keep=tmp_path / "keep")
    assert result.returncode == 3 and "part00" in result.stderr
    carried(tmp_path, device, ["abl_x.tar.gz.part00", "abl_x.tar.gz.part01"])
    assert carry(device, "join", "abl_x", keep=tmp_path / "keep").returncode == 0
    assert (device / ".gpucarry" / "abl_x.tar.gz").read_bytes() == split_archive.read_bytes()


def test_a_damaged_part_is_refused(tmp_path, split_archive):
    device = tmp_path / "device"
    (tmp_path / ".gpucarry" / "abl_x.tar.gz.part01").write_bytes(b"not the part")
    carried(tmp_path, device, sorted(os.listdir(tmp_path / ".gpucarry")))
    result = carry(device, "join", "abl_x", keep=tmp_path / "keep")
    assert result.returncode == 3 and "do not match" in result.stderr
    assert not (device / ".gpucarry" / "abl_x.tar.gz").exists()


def test_an_archive_carried_whole_is_left_alone(tmp_path):
    (tmp_path / ".gpucarry").mkdir()
    (tmp_path / ".gpucarry" / "abl_y.tar.gz").write_bytes(b"whole")
    assert carry(tmp_path, "join", "abl_y").returncode == 0
    assert (tmp_path / ".gpucarry" / "abl_y.tar.gz").read_bytes() == b"whole"


def test_parts_without_a_hash_are_joined_and_not_kept(tmp_path):
    """Parts that came all at once (an archive brought back and carried as it came) are joined as
    before; kept, they would overwrite an archive carried whole in a later call."""
    (tmp_path / ".gpucarry").mkdir()
    (tmp_path / ".gpucarry" / "abl_z.tar.gz.part00").write_bytes(b"old-")
    (tmp_path / ".gpucarry" / "abl_z.tar.gz.part01").write_bytes(b"run")
    assert carry(tmp_path, "join", "abl_z").returncode == 0
    assert (tmp_path / ".gpucarry" / "abl_z.tar.gz").read_bytes() == b"old-run"
    for part in (tmp_path / ".gpucarry").glob("abl_z.tar.gz.part*"):
        part.unlink()
    (tmp_path / ".gpucarry" / "abl_z.tar.gz").write_bytes(b"newer run")  # a later call, carried whole
    assert carry(tmp_path, "join", "abl_z").returncode == 0
    assert (tmp_path / ".gpucarry" / "abl_z.tar.gz").read_bytes() == b"newer run"
