"""Nothing silent, nothing lost: every damaged or mismatched thing a training run can meet gives a
verified fallback or one line, never a run that trains on. Each test damages something real: bytes
of orbax's own files, real tar.gz archives, real configs and base-policy manifests (no mocks).
docs/RELIABILITY.md lists each case with what the user sees.

The runs are the pure-JAX task of tests/synthetic_env.py (no MJX), made once per pytest run; the
command-line cases stop before anything compiles."""

import json
import os
import shutil
import tarfile

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest

import bcp_jax
import synthetic_env as se
import train as train_cli
from bcp_jax import checkpoint
from bcp_jax.run_loop import NonFiniteError, train
from bcp_jax.trainer import make_train_step

SYNTHETIC = ["head.width=32", "head.num_heads=2", "head.num_layers=1", "horizons.prediction_horizon=20",
             "horizons.candidates=[5,10,15,20]", "grpo.rollout_epochs=1", "grpo.batch_decisions=256",
             "grpo.instances_per_step=2", "checkpoint_every=1"]


def config(out_dir, *extra):
    return bcp_jax.load_config(bcp_jax.BCPConfig, None, [*SYNTHETIC, f"out_dir={json.dumps(str(out_dir))}", *extra])


def quiet(text):
    pass


@pytest.fixture(scope="session")
def finished_run(tmp_path_factory):
    """A 4-step run (checkpoints 2, 3, 4 kept) with its archive; tests work on copies."""
    root = tmp_path_factory.mktemp("finished")
    result = train(config(root / "run", "optim.train_steps=4"), se.JumpingGoalEnv(), se.Policy(), log=quiet,
                   archive=str(root / "run.tar.gz"))
    assert result.finished and result.step == 4
    return root


@pytest.fixture
def run_copy(finished_run, tmp_path):
    shutil.copytree(finished_run / "run", tmp_path / "run")
    return tmp_path / "run"


@pytest.fixture(scope="session")
def like():
    """A fresh TrainState of the synthetic config: the structure checkpoints restore into."""
    functions = make_train_step(config("unused"), se.JumpingGoalEnv(), se.base_policy, None)
    return jax.jit(functions.init)(jax.random.key(0))


def raw_restore(run_dir, step):
    """What orbax itself reads (no digest check), or the error it raises."""
    with checkpoint.quiet_orbax():
        return checkpoint.manager(str(run_dir)).restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(), digest=ocp.args.JsonRestore()))["state"]


def changed_parts(before, after):
    return {part for part in before
            if any(not np.array_equal(np.asarray(a), np.asarray(b)) for a, b in
                   zip(jax.tree_util.tree_leaves(before[part]), jax.tree_util.tree_leaves(after[part])))}


def corrupt_silently(run_dir, step, part):
    """Overwrites 8 bytes of one of checkpoint `step`'s data files so that orbax still reads it
    without an error but `part` (params, opt_state) comes back changed: the damage that used to
    train on unnoticed. Tries positions in every data file until one does that; returns it."""
    clean = raw_restore(run_dir, step)
    data = run_dir / "checkpoints" / str(step) / "state" / "ocdbt.process_0" / "d"
    for path in sorted(data.iterdir(), key=lambda p: -p.stat().st_size):
        original = path.read_bytes()
        for offset in range(16, len(original) - 8, max(8, len(original) // 24)):
            path.write_bytes(original[:offset] + b"\x7f" * 8 + original[offset + 8:])
            try:
                if changed_parts(clean, raw_restore(run_dir, step)) == {part}:
                    return f"{path.name}@{offset}"
            except Exception:
                pass
            path.write_bytes(original)
    pytest.fail(f"no 8-byte overwrite changed only {part} silently")


def restore(run_dir, like, notes):
    return checkpoint.restore_latest(checkpoint.manager(str(run_dir)), like, log=notes.append)


# ----------------------------------------------------------------------------- checkpoints


@pytest.mark.parametrize("part", ["params", "opt_state"])
def test_changed_bytes_that_orbax_reads_without_error_are_caught_by_the_digest(run_copy, like, part):
    where = corrupt_silently(run_copy, 4, part)
    notes = []
    state = restore(run_copy, like, notes)
    assert int(state.step) == 3, (where, notes)
    assert len(notes) == 1 and "\n" not in notes[0]
    assert f"checkpoints/4: RunError: {part} does not match its sha256 digest" in notes[0], notes
    (moved,) = os.listdir(run_copy / "damaged_checkpoints")
    assert moved.startswith("4-") and sorted(os.listdir(run_copy / "checkpoints")) == ["2", "3"]


def test_a_changed_digest_is_caught_too(run_copy, like):
    """The digest (a JSON item of the same orbax checkpoint) is itself checked: here the key's."""
    digest_file = run_copy / "checkpoints" / "4" / "digest" / "metadata"
    digest = json.loads(digest_file.read_text())
    digest["sha256"]["key_data"] = "0" * 64
    digest_file.write_text(json.dumps(digest))
    notes = []
    assert int(restore(run_copy, like, notes).step) == 3
    assert "key_data does not match its sha256 digest" in notes[0], notes


def _damage_files(step_dir, how):
    for path in step_dir.rglob("*"):
        if not path.is_file() or (how != "all files truncated" and path.parent.name != "d"):
            continue
        if how == "data files zeroed":
            path.write_bytes(b"\0" * path.stat().st_size)
        else:
            path.write_bytes(path.read_bytes()[: path.stat().st_size // 3])


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("how", ["all files truncated", "data files truncated", "data files zeroed"])
def test_a_damaged_checkpoint_is_one_line_not_a_flood_of_tracebacks(run_copy, like, capfd, how):
    _damage_files(run_copy / "checkpoints" / "4", how)
    capfd.readouterr()
    notes = []
    assert int(restore(run_copy, like, notes).step) == 3
    captured = capfd.readouterr()
    assert len(notes) == 1 and "skipping damaged checkpoint" in notes[0], notes
    assert (captured.out + captured.err).strip() == "", (captured.out + captured.err)[-2000:]


def test_a_second_save_of_a_step_replaces_the_first(tmp_path, like):
    """orbax keeps an existing checkpoint of the same step and reports nothing; a redone step must
    be what is on disk afterwards (and it is read back against its digest)."""
    manager = checkpoint.manager(str(tmp_path))
    checkpoint.save_state(manager, like.replace(step=like.step + 3))
    changed = like.replace(step=like.step + 3, params=jax.tree_util.tree_map(lambda x: x + 1.0, like.params))
    checkpoint.save_state(manager, changed)
    back = checkpoint.restore_latest(checkpoint.manager(str(tmp_path)), like, log=quiet)
    for a, b in zip(jax.tree_util.tree_leaves(back.params), jax.tree_util.tree_leaves(changed.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_retention_keeps_three_and_never_the_verified_one_out(tmp_path, like):
    manager = checkpoint.manager(str(tmp_path))
    for step in range(1, 6):
        checkpoint.save_state(manager, like.replace(step=like.step + step), keep=3)
    assert sorted(manager.all_steps()) == [3, 4, 5]
    for step in (6, 7):  # written without their read-back: not verified
        checkpoint.save_tree(manager, step, checkpoint._to_tree(like.replace(step=like.step + step)))
    checkpoint.prune(manager, keep=1, verified=5)
    assert sorted(manager.all_steps()) == [5, 7]


def test_a_save_older_than_the_newest_checkpoint_is_not_lost(tmp_path, like):
    """orbax skips (with a warning only) a save older than its newest checkpoint: a resume from an
    older step moves the newer ones aside first, and a skipped save is an error, not a silence."""
    manager = checkpoint.manager(str(tmp_path))
    checkpoint.save_state(manager, like.replace(step=like.step + 9))
    with pytest.raises(checkpoint.RunError, match="does not read back as written"):
        checkpoint.save_state(manager, like.replace(step=like.step + 2))
    notes = []
    checkpoint.set_aside_newer(manager, 2, log=notes.append)
    checkpoint.save_state(manager, like.replace(step=like.step + 2))
    assert sorted(manager.all_steps()) == [2] and "newer checkpoints [9]" in notes[0]
    assert os.listdir(tmp_path / "superseded_checkpoints")[0].startswith("9-")


def test_seeds_resumed_at_an_older_step_save_again(tmp_path):
    """Seed 1's newest checkpoint is damaged, so both seeds resume at the step before it; seed 0's
    newer checkpoint is moved aside, or orbax would skip (with only a warning) every save after."""
    cfg = config(tmp_path / "run", "optim.train_steps=3", "seeds=2")
    train(cfg, se.JumpingGoalEnv(), se.Policy(), log=quiet)
    corrupt_silently(tmp_path / "run" / "seed_1", 3, "params")
    notes = []
    result = train(config(tmp_path / "run", "optim.train_steps=4", "seeds=2"), se.JumpingGoalEnv(), se.Policy(),
                   log=notes.append)
    assert result.finished and result.step == 4
    assert any("seed_1/checkpoints/3" in note and "params does not match" in note for note in notes), notes
    assert any("resuming at step 2: moved the newer checkpoints [3]" in note for note in notes), notes
    for k in range(2):
        assert sorted(checkpoint.manager(str(tmp_path / "run" / f"seed_{k}")).all_steps()) == [2, 3, 4]
    assert os.listdir(tmp_path / "run" / "seed_0" / "superseded_checkpoints")[0].startswith("3-")


def test_all_checkpoints_damaged_refuses_twice_then_fresh_keeps_the_old_run(run_copy):
    for path in (run_copy / "checkpoints").rglob("*"):
        if path.is_file() and path.parent.name == "d":
            path.write_bytes(b"\0" * path.stat().st_size)
    metrics = (run_copy / "metrics.jsonl").read_text()
    more = config(run_copy, "optim.train_steps=5")
    with pytest.raises(checkpoint.RunError, match="no readable checkpoint"):
        train(more, se.JumpingGoalEnv(), se.Policy(), log=quiet)
    with pytest.raises(checkpoint.RunError) as refused:  # the second run must not start over either
        train(more, se.JumpingGoalEnv(), se.Policy(), log=quiet)
    message = str(refused.value)
    assert "\n" not in message and "refusing to start over at step 0" in message and "--fresh" in message
    assert "metrics.jsonl (4 rows)" in message and "damaged_checkpoints/ (3 set-aside" in message
    assert (run_copy / "metrics.jsonl").read_text() == metrics
    notes = []
    moved = checkpoint.move_previous_run(str(run_copy), log=notes.append)  # what --fresh does
    with open(os.path.join(moved, "metrics.jsonl")) as f:
        assert f.read() == metrics
    assert sorted(os.listdir(run_copy)) == ["previous_runs"] and len(notes) == 1
    result = train(more, se.JumpingGoalEnv(), se.Policy(), log=quiet)
    assert result.finished and result.step == 5


def test_a_run_whose_last_steps_were_refused_does_not_finish(run_copy):
    with pytest.raises(NonFiniteError) as stopped:  # 2 refused steps: fewer than the stop rule's 3
        train(config(run_copy, "optim.train_steps=6"), se.JumpingGoalEnv(), se.NanPolicy(), log=quiet)
    message = str(stopped.value)
    assert "stopped at step 6 of 6" in message and "last good checkpoint is step 4" in message, message
    assert (run_copy / "checkpoints" / "4").is_dir()


def test_the_stop_message_names_no_checkpoint_that_does_not_exist(tmp_path):
    with pytest.raises(NonFiniteError) as stopped:
        train(config(tmp_path / "run", "optim.train_steps=3", "checkpoint_every=10"), se.JumpingGoalEnv(),
              se.NanPolicy(), log=quiet)
    assert "no checkpoint was written yet" in str(stopped.value) and "step 0" not in str(stopped.value)
    assert not (tmp_path / "run" / "checkpoints").exists() or not os.listdir(tmp_path / "run" / "checkpoints")
    # metrics of steps before the first checkpoint was due are all it left: a rerun starts over
    notes = []
    result = train(config(tmp_path / "run", "optim.train_steps=3", "checkpoint_every=10"), se.JumpingGoalEnv(),
                   se.Policy(), log=notes.append)
    assert result.finished and any("stopped before its first checkpoint" in note for note in notes), notes
    assert [json.loads(line)["step"] for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()] == [1, 2, 3]


# ----------------------------------------------------------------------------- resume only the same run


@pytest.mark.parametrize("override, key", [
    ("base_policy=act", "base_policy"), ("setting=randomized", "setting"), ("reward.kind=success", "reward.kind"),
    ("grpo.temperature=1.6", "grpo.temperature"), ("optim.learning_rate=3e-4", "optim.learning_rate"),
    ("seed=1", "seed"), ("grpo.instances_per_step=3", "grpo.instances_per_step"), ("head.width=16", "head.width"),
])
def test_resuming_with_another_config_is_refused_and_changes_nothing(run_copy, override, key):
    manifest = (run_copy / checkpoint.MANIFEST).read_bytes()
    cfg = config(run_copy, override, "head.num_heads=2")
    with pytest.raises(checkpoint.RunError) as refused:
        train(cfg, se.JumpingGoalEnv(), se.Policy(), log=quiet)
    message = str(refused.value)
    before = checkpoint._flat(json.loads(manifest)["run_config"])[key]
    after = checkpoint._flat(bcp_jax.to_dict(cfg))[key]
    assert f"{key}={before!r}" in message and f"{key}={after!r}" in message, message
    assert "--fresh" in message and "another out_dir" in message and "\n" not in message
    assert (run_copy / checkpoint.MANIFEST).read_bytes() == manifest


def test_resuming_on_another_base_policy_with_the_same_name_is_refused(tmp_path):
    from bcp_jax.base.export import read_policy_manifest

    flow, act = read_policy_manifest("flow"), read_policy_manifest("act")
    cfg = config(tmp_path / "run")
    checkpoint.write_manifest(str(tmp_path / "run"), cfg, flow)
    with pytest.raises(checkpoint.RunError, match="trained on a base policy with sha256 .* now has sha256"):
        checkpoint.check_same_run(checkpoint.read_manifest(str(tmp_path / "run")), cfg, str(tmp_path / "run"), act)
    checkpoint.check_same_run(checkpoint.read_manifest(str(tmp_path / "run")), cfg, str(tmp_path / "run"), flow)


def test_train_steps_checkpoint_every_and_out_dir_may_change(finished_run, tmp_path):
    checkpoint.extract_archive(str(finished_run / "run.tar.gz"), str(tmp_path / "elsewhere"))
    notes = []
    result = train(config(tmp_path / "elsewhere", "optim.train_steps=5", "checkpoint_every=5"), se.JumpingGoalEnv(),
                   se.Policy(), log=notes.append)
    assert result.finished and result.step == 5 and any("from step 4" in note for note in notes), notes


def test_a_run_of_the_previous_format_is_read_unverified_and_not_resumed(tmp_path):
    run = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "results", "runs",
                       "abl_temperature_1_6", "run.tar.gz")  # a committed run of the previous format
    checkpoint.extract_archive(run, str(tmp_path / "old"))
    notes = []
    head = checkpoint.load_head(str(tmp_path / "old"), log=notes.append)
    assert head.step == 300 and notes == [f"{tmp_path / 'old'}: a run of format_version 2, whose checkpoints "
                                          "carry no digest: checkpoint 300 was read unverified"]
    with pytest.raises(checkpoint.RunError, match="format_version=2, this bcp-jax writes 3; to start a new run"):
        checkpoint.check_same_run(checkpoint.read_manifest(str(tmp_path / "old")), head.config, str(tmp_path / "old"))


# ----------------------------------------------------------------------------- archives


def _flip(data: bytes, index: int) -> bytes:
    return data[:index] + bytes([data[index] ^ 0x55]) + data[index + 1:]


DAMAGES = {
    "crc": lambda data: _flip(data, len(data) - 8),  # the gzip trailer's CRC32
    "length": lambda data: _flip(data, len(data) - 2),  # the trailer's length
    "truncated": lambda data: data[: len(data) * 2 // 3],
    "compressed byte": lambda data: _flip(data, len(data) // 2),
}


@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_a_damaged_archive_is_refused_before_anything_is_unpacked(finished_run, tmp_path, damage):
    archive = tmp_path / "run.tar.gz"
    archive.write_bytes(DAMAGES[damage]((finished_run / "run.tar.gz").read_bytes()))
    with pytest.raises(checkpoint.RunError) as refused:
        checkpoint.extract_archive(str(archive), str(tmp_path / "out"))
    assert str(archive) in str(refused.value) and "\n" not in str(refused.value)
    assert not (tmp_path / "out").exists()
    assert [name for name in os.listdir(tmp_path) if name.startswith(".extract-")] == []


def test_a_crc_error_is_named_as_such(finished_run, tmp_path):
    archive = tmp_path / "run.tar.gz"
    archive.write_bytes(DAMAGES["crc"]((finished_run / "run.tar.gz").read_bytes()))
    with pytest.raises(checkpoint.RunError, match="CRC check failed"):
        checkpoint.verify_archive(str(archive))


def test_an_archive_without_a_manifest_is_not_a_run(finished_run, tmp_path):
    archive = tmp_path / "other.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:
        tar.add(finished_run / "run" / "metrics.jsonl", arcname="metrics.jsonl")
    with pytest.raises(checkpoint.RunError, match="not a BCP run archive"):
        checkpoint.extract_archive(str(archive), str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_a_damaged_checkpoint_inside_an_intact_archive_falls_back(finished_run, run_copy, tmp_path, like):
    """A checkpoint damaged before it was archived: the archive is sound, the digest is not."""
    corrupt_silently(run_copy, 4, "params")
    checkpoint.write_archive(str(run_copy), str(tmp_path / "again.tar.gz"), 4)
    checkpoint.extract_archive(str(tmp_path / "again.tar.gz"), str(tmp_path / "out"))
    notes = []
    with pytest.raises(checkpoint.RunError, match="no readable checkpoint"):  # it holds checkpoint 4 only
        restore(tmp_path / "out", like, notes)
    assert "params does not match its sha256 digest" in notes[0]
    with pytest.raises(checkpoint.RunError, match="refusing to start over"):
        train(config(tmp_path / "out", "optim.train_steps=5"), se.JumpingGoalEnv(), se.Policy(), log=quiet)


# ----------------------------------------------------------------------------- one line for every bad input


def one_line_error(capsys, argv):
    code = train_cli.main(argv)
    captured = capsys.readouterr()
    assert code == 2, captured
    assert len(captured.err.strip().splitlines()) == 1 and "Traceback" not in captured.err, captured.err
    return captured.err.strip()


CPU = ["--config", "configs/cpu.toml"]


@pytest.mark.parametrize("override", ["grpo.temperature=nan", "optim.learning_rate=inf", "reward.delta_plus=inf",
                                      "head.init_std=nan", "grpo.clip_high=-inf", "optim.grad_clip=nan"])
def test_non_finite_numbers_are_refused(capsys, override):
    err = one_line_error(capsys, [*CPU, override])
    assert override.split("=")[0] in err and "finite" in err


@pytest.mark.parametrize("limit", ["-5", "0", "nan", "inf"])
def test_a_time_limit_that_is_not_positive_is_refused(capsys, limit):
    assert "--time-limit" in one_line_error(capsys, [*CPU, "--time-limit", limit])


@pytest.mark.parametrize("key", ["out_dir", "base_policy"])
def test_an_empty_path_is_refused(capsys, key):
    assert f"{key}='' must not be empty" in one_line_error(capsys, [*CPU, f'{key}=""'])


def test_an_unknown_key_suggests_the_closest_one(capsys):
    assert "(did you mean optim.train_steps?)" in one_line_error(capsys, [*CPU, "train_steps=3"])
    assert "(did you mean grpo.temperature?)" in one_line_error(capsys, [*CPU, "grpo.temprature=1"])


def test_an_unwritable_out_dir_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("")  # a directory below a file can never be made (not even by root)
    err = one_line_error(capsys, [*CPU, f"out_dir={json.dumps(str(tmp_path / 'file' / 'run'))}"])
    assert "cannot be written" in err


@pytest.fixture
def base_copy(tmp_path):
    from bcp_jax.base.export import resolve_policy_path

    target = tmp_path / "base"
    shutil.copytree(resolve_policy_path("flow"), target)
    return target


def _damage_base(base, how):
    manifest = base / "manifest.json"
    if how == "missing manifest":
        manifest.unlink()
    elif how == "broken manifest":
        manifest.write_text(manifest.read_text()[:50])
    elif how == "manifest without spec":
        man = json.loads(manifest.read_text())
        del man["spec"]
        manifest.write_text(json.dumps(man))
    elif how == "changed bytes":
        blob = base / json.loads(manifest.read_text()).get("blob", "policy.jaxexport")
        blob.write_bytes(_flip(blob.read_bytes(), blob.stat().st_size // 2))


@pytest.mark.parametrize("how", ["missing manifest", "broken manifest", "manifest without spec", "changed bytes"])
def test_a_broken_base_policy_is_one_line(tmp_path, base_copy, capsys, how):
    _damage_base(base_copy, how)
    err = one_line_error(capsys, [*CPU, f"base_policy={json.dumps(str(base_copy))}",
                                  f"out_dir={json.dumps(str(tmp_path / 'run'))}"])
    assert str(base_copy) in err


def test_another_prediction_horizon_than_the_base_is_one_line(tmp_path, capsys):
    err = one_line_error(capsys, [*CPU, "horizons.prediction_horizon=40", "horizons.candidates=[20,30,40]",
                                  f"out_dir={json.dumps(str(tmp_path / 'run'))}"])
    assert "horizon" in err and "40" in err


def test_distributed_without_a_cluster_is_one_line(tmp_path, capsys):
    err = one_line_error(capsys, [*CPU, "--distributed", f"out_dir={json.dumps(str(tmp_path / 'run'))}"])
    assert "--distributed" in err and "leave --distributed out" in err


def test_a_damaged_archive_on_the_command_line_is_one_line(finished_run, tmp_path, capsys):
    archive = tmp_path / "run.tar.gz"
    archive.write_bytes(DAMAGES["crc"]((finished_run / "run.tar.gz").read_bytes()))
    err = one_line_error(capsys, [*CPU, "--resume-from", str(archive), f"out_dir={json.dumps(str(tmp_path / 'run'))}"])
    assert str(archive) in err and "CRC" in err
    assert not (tmp_path / "run" / checkpoint.MANIFEST).exists()
