"""The BCP trainer and its run loop on a pure-JAX task with a known answer (tests/synthetic_env.py):
learning, compile counts, seeds as a batch dimension, data parallelism, the non-finite guard,
resume after SIGKILL (directory and archive), damaged checkpoints and archives."""

import json
import os
import signal
import subprocess
import sys
import tarfile
import textwrap
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcp_jax
import synthetic_env as se
from bcp_jax import checkpoint
from bcp_jax.run_loop import NonFiniteError, train
from bcp_jax.trainer import Decision, learning_rate_at, make_train, make_train_step, minibatches

TESTS = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(TESTS)
SYNTHETIC = ["head.width=32", "head.num_heads=2", "head.num_layers=1", "horizons.prediction_horizon=20",
             "horizons.candidates=[5,10,15,20]", "grpo.rollout_epochs=1", "grpo.batch_decisions=256"]


def synthetic_config(*extra):
    return bcp_jax.load_config(bcp_jax.BCPConfig, None, [*SYNTHETIC, *extra])


def leaves_equal(a, b, **tolerance):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        if tolerance:
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), **tolerance)
        else:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# ----------------------------------------------------------------------------- pure pieces


def test_minibatches_put_real_decisions_first_and_count_none_twice():
    mask = jnp.array([0, 1, 0, 1, 1, 0, 1], jnp.float32)
    decisions = Decision(index=jnp.arange(7), logp_old=jnp.zeros(7), features={"tokens": jnp.arange(7.0)[:, None]},
                         advantage=jnp.ones(7), mask=mask)
    batches = minibatches(decisions, jax.random.key(0), 3)
    assert batches.mask.shape == (3, 3)
    assert batches.features["tokens"].shape == (3, 3, 1)
    flat_index, flat_mask = np.asarray(batches.index).reshape(-1), np.asarray(batches.mask).reshape(-1)
    assert sorted(flat_index[:4].tolist()) == [1, 3, 4, 6]  # the real ones first
    assert flat_mask.sum() == 4  # the wrapped-around repeats count zero
    assert np.all(flat_mask[:4] == 1)


def test_cosine_schedule_spans_the_whole_run():
    optim = bcp_jax.OptimConfig(schedule="cosine", train_steps=300)
    total = 300 * 2 * 16
    assert float(learning_rate_at(optim, 0, total)) == pytest.approx(1e-4)
    assert float(learning_rate_at(optim, total // 2, total)) == pytest.approx(5e-5, rel=1e-3)
    assert float(learning_rate_at(optim, total, total)) == pytest.approx(0.0, abs=1e-9)
    # At training step 40 of 300 (the old schedule's zero) the rate is still near its start.
    assert float(learning_rate_at(optim, 40 * 2 * 16, total)) > 9e-5


# ----------------------------------------------------------------------------- the train step


def exported_base_policy():
    """The synthetic base through jax.export, as the shipped bases are loaded (its calls commit
    the step's outputs to the device: what made the second step recompile)."""
    batch = jax.export.symbolic_shape("b")[0]
    obs = {"features": jax.ShapeDtypeStruct((batch, 4), jnp.float32), "goal": jax.ShapeDtypeStruct((batch,), jnp.float32)}
    exported = jax.export.export(jax.jit(lambda o, key_data: se.base_policy(None, o, key_data)), platforms=("cpu",))(
        obs, jax.ShapeDtypeStruct((2,), jnp.uint32))
    exported = jax.export.deserialize(exported.serialize())
    return lambda params, o, key: dict(exported.call(o, jax.random.key_data(key)))


def test_train_step_compiles_once_over_three_steps(caplog):
    import logging

    from bcp_jax.trainer import place_state

    functions = make_train_step(synthetic_config("grpo.instances_per_step=2"), se.JumpingGoalEnv(),
                                exported_base_policy(), None)
    step = jax.jit(functions.train_step)
    state = place_state(functions.init(jax.random.key(0)))  # as the run loop does
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        for _ in range(3):
            state, metrics = step(state)
    compiles = [r for r in caplog.records if "Compiling jit(train_step)" in r.getMessage()]
    assert len(compiles) == 1, [r.getMessage()[:200] for r in compiles]
    assert int(state.step) == 3
    assert float(metrics["guard/nonfinite"]) == 0.0


def test_rollout_epochs_multiply_the_episodes():
    env = se.JumpingGoalEnv()
    one = make_train_step(synthetic_config("grpo.instances_per_step=2"), env, se.base_policy, None)
    four = make_train_step(synthetic_config("grpo.instances_per_step=2", "grpo.rollout_epochs=4"), env,
                           se.base_policy, None)
    assert (one.num_envs, four.num_envs) == (16, 64)
    result = jax.jit(four.rollout)(four.init(jax.random.key(0)).params, jax.random.key(1))
    assert result.success.shape == (64,)
    assert four.block_size == 5
    # The loop stops at the block where the longest episode ended: no env ever idles in between.
    longest = int(jnp.max(result.executed_steps))
    assert int(result.simulated_steps) == -(-longest // 5) * 5


def test_planning_only_the_envs_that_replan_changes_nothing():
    """plan_batch (compacted planner passes) against the whole-batch planner: same episodes."""
    env, results = se.JumpingGoalEnv(), []
    for plan_batch in (0, 3):
        functions = make_train_step(synthetic_config("grpo.instances_per_step=2", f"grpo.plan_batch={plan_batch}"),
                                    env, se.base_policy, None)
        results.append(jax.jit(functions.rollout)(functions.init(jax.random.key(0)).params, jax.random.key(4)))
    for name in ("success", "calls", "executed_steps", "steps_chosen", "decision_mask"):
        np.testing.assert_array_equal(np.asarray(getattr(results[0], name)), np.asarray(getattr(results[1], name)))
    leaves_equal(results[0].records, results[1].records)


def test_a_non_finite_step_is_not_applied():
    def nan_policy(params, obs, key):
        out = se.base_policy(params, obs, key)
        return dict(out, velocity=jnp.full_like(out["velocity"], jnp.nan))

    functions = make_train_step(synthetic_config("grpo.instances_per_step=2"), se.JumpingGoalEnv(), nan_policy, None)
    state = functions.init(jax.random.key(0))
    # init saw NaN features too; give the head finite parameters, as a trained head would have
    state = state.replace(params=jax.tree_util.tree_map(jnp.nan_to_num, state.params))
    new_state, metrics = jax.jit(functions.train_step)(state)
    assert float(metrics["guard/nonfinite"]) == 1.0
    assert int(new_state.nonfinite_streak) == 1
    leaves_equal(state.params, new_state.params)


# ----------------------------------------------------------------------------- learning with a known answer


def test_training_reaches_the_closed_form_optimum():
    """From the untrained head to near the optimum (success 1.0), with horizons that do not
    overshoot the replanning window; docs/BCP.md reports the curve (scripts/synthetic_learning.py)."""
    cfg = synthetic_config("grpo.instances_per_step=16", "optim.learning_rate=1e-3")
    functions = make_train_step(cfg, se.JumpingGoalEnv(), se.base_policy, None)
    step = jax.jit(functions.train_step)
    state = functions.init(jax.random.key(0))
    history = []
    for _ in range(120):
        state, metrics = step(state)
        history.append(float(metrics["charts/success_rate"]))
    untrained, trained = np.mean(history[:5]), np.mean(history[-20:])
    assert untrained < 0.75
    assert trained > 0.93, (untrained, trained)
    # The chosen horizons follow the closed form: before the jump, never past the window.
    result = jax.jit(functions.rollout)(state.params, jax.random.key(123))
    delta = np.asarray(result.records["tokens"][..., 0, 0]) * se.HORIZON  # t_jump - t at each decision
    made = np.asarray(result.decision_mask)
    adaptive = (np.arange(made.shape[0]) % cfg.grpo.group_size) != cfg.grpo.group_size - 1
    chosen = np.asarray(result.steps_chosen)
    before = made & adaptive[:, None] & (delta > 0) & (delta < se.HORIZON)
    within = chosen[before] <= delta[before] + se.SLACK - 1
    assert within.mean() > 0.9, within.mean()


# ----------------------------------------------------------------------------- seeds as a batch dimension


def test_vmapped_seeds_equal_single_seed_runs():
    cfg = synthetic_config("grpo.instances_per_step=2")
    run = make_train(cfg, se.JumpingGoalEnv(), se.base_policy, None, num_steps=3)
    keys = jnp.stack([jax.random.key(0), jax.random.key(1)])
    both_state, both_metrics = jax.jit(jax.vmap(run))(keys)
    for k in range(2):
        state, metrics = jax.jit(run)(keys[k])
        leaves_equal(jax.tree_util.tree_map(lambda x: x[k], both_state.params), state.params, rtol=1e-5, atol=1e-6)
        for name in metrics:
            np.testing.assert_allclose(np.asarray(both_metrics[name][k]), np.asarray(metrics[name]), rtol=1e-5,
                                       atol=1e-6, err_msg=name)


def test_run_loop_trains_seeds_at_once(tmp_path):
    cfg = synthetic_config("grpo.instances_per_step=2", "optim.train_steps=2", "seeds=2", "checkpoint_every=1",
                           f"out_dir={json.dumps(str(tmp_path / 'run'))}")
    result = train(cfg, se.JumpingGoalEnv(), se.Policy(), log=lambda text: None)
    assert result.finished and result.step == 2
    for k in range(2):
        run_dir = tmp_path / "run" / f"seed_{k}"
        assert checkpoint.read_manifest(str(run_dir))["config"]["seed"] == k
        assert len((run_dir / "metrics.jsonl").read_text().splitlines()) == 2
        assert checkpoint.load_head(str(run_dir), log=lambda text: None).step == 2


# ----------------------------------------------------------------------------- data parallel


def test_data_parallel_equals_one_device():
    script = textwrap.dedent(f"""
        import os, sys
        os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
        sys.path.insert(0, {TESTS!r})
        import jax, numpy as np, bcp_jax
        import synthetic_env as se
        from bcp_jax.trainer import data_mesh, make_train_step
        assert len(jax.devices()) == 2, jax.devices()
        cfg = bcp_jax.load_config(bcp_jax.BCPConfig, None, {SYNTHETIC!r} + ["grpo.instances_per_step=2"])
        out = []
        for mesh in (None, data_mesh()):
            f = make_train_step(cfg, se.JumpingGoalEnv(), se.base_policy, None, mesh=mesh)
            step = jax.jit(f.train_step)
            state = f.init(jax.random.key(0))
            for _ in range(2):
                state, metrics = step(state)
            out.append((state.params, metrics))
        for a, b in zip(jax.tree_util.tree_leaves(out[0]), jax.tree_util.tree_leaves(out[1])):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
        print("EQUAL", float(out[1][1]["charts/success_rate"]))
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert "EQUAL" in done.stdout, done.stdout + done.stderr[-3000:]


def test_a_head_saved_on_another_topology_loads_here(tmp_path):
    """A run trained on a GPU is evaluated on a CPU: its checkpoint records shardings of devices
    this process does not have (here: device 1 of 2 CPU devices, read by a one-device process),
    and load_head must put the parameters on this process's device instead of failing."""
    run_dir = tmp_path / "run"
    script = textwrap.dedent(f"""
        import os
        os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
        import jax, numpy as np, orbax.checkpoint as ocp, bcp_jax
        from bcp_jax import checkpoint
        other = jax.devices()[1]
        params = {{"w": jax.device_put(np.arange(6, dtype=np.float32).reshape(2, 3), other)}}
        checkpoint.write_manifest({str(run_dir)!r}, bcp_jax.BCPConfig())
        manager = checkpoint.manager({str(run_dir)!r})
        checkpoint.save_tree(manager, 4, {{"params": params}})
        print("SAVED")
    """)
    os.makedirs(run_dir)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert "SAVED" in done.stdout, done.stdout + done.stderr[-3000:]
    assert len(jax.devices()) == 1
    notes = []
    head = checkpoint.load_head(str(run_dir), log=notes.append)
    assert head.step == 4 and notes == []  # read, not skipped as damaged
    np.testing.assert_array_equal(np.asarray(head.params["w"]), np.arange(6, dtype=np.float32).reshape(2, 3))
    assert head.params["w"].devices() == {jax.devices()[0]}


# ----------------------------------------------------------------------------- runs that survive their machine

RUNNER = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[1])
    import bcp_jax, synthetic_env as se
    from bcp_jax.run_loop import train
    out_dir, steps, archive = sys.argv[2], int(sys.argv[3]), sys.argv[4] or None
    cfg = bcp_jax.load_config(bcp_jax.BCPConfig, None, json.loads(sys.argv[5]) + [
        "grpo.instances_per_step=2", f"optim.train_steps={steps}", "checkpoint_every=2", f"out_dir={json.dumps(out_dir)}"])
    train(cfg, se.JumpingGoalEnv(), se.Policy(), archive=archive, log=lambda text: print(text, flush=True))
    print("FINISHED", flush=True)
""")


def _run(out_dir, steps, archive=""):
    return subprocess.Popen([sys.executable, "-c", RUNNER, TESTS, str(out_dir), str(steps), archive,
                             json.dumps(SYNTHETIC)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _final(out_dir):
    head = checkpoint.load_head(str(out_dir), log=lambda text: None)
    rows = [json.loads(line) for line in (out_dir / "metrics.jsonl").read_text().splitlines()]
    return head.params, [{k: v for k, v in row.items() if k != "seconds"} for row in rows]


def _kill_after_checkpoint(process, out_dir, step):
    target = out_dir / "checkpoints" / str(step)
    deadline = time.time() + 300
    while not target.is_dir() and time.time() < deadline and process.poll() is None:
        time.sleep(0.05)
    assert target.is_dir(), process.stdout.read() if process.poll() is not None else "no checkpoint in time"
    process.send_signal(signal.SIGKILL)
    process.wait()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("uninterrupted") / "run"
    process = _run(out_dir, 6)
    output, _ = process.communicate(timeout=600)
    assert "FINISHED" in output, output
    return _final(out_dir)


def test_sigkill_then_resume_gives_the_uninterrupted_run(tmp_path, uninterrupted):
    out_dir = tmp_path / "run"
    _kill_after_checkpoint(_run(out_dir, 6), out_dir, 2)
    output, _ = _run(out_dir, 6).communicate(timeout=600)
    assert "resuming" in output and "FINISHED" in output, output
    params, rows = _final(out_dir)
    leaves_equal(params, uninterrupted[0])
    assert rows == uninterrupted[1]


def test_sigkill_then_resume_from_the_archive(tmp_path, uninterrupted):
    first, archive = tmp_path / "first", tmp_path / "run.tar.gz"
    _kill_after_checkpoint(_run(first, 6, str(archive)), first, 4)
    deadline = time.time() + 60
    while not archive.exists() and time.time() < deadline:
        time.sleep(0.05)
    second = tmp_path / "second"
    checkpoint.extract_archive(str(archive), str(second))  # what train.py --resume-from does
    output, _ = _run(second, 6, str(archive)).communicate(timeout=600)
    assert "FINISHED" in output, output
    params, rows = _final(second)
    leaves_equal(params, uninterrupted[0])
    assert rows == uninterrupted[1]


def test_time_limit_checkpoints_stops_and_resumes(tmp_path):
    cfg = synthetic_config("grpo.instances_per_step=2", "optim.train_steps=4", "checkpoint_every=10",
                           f"out_dir={json.dumps(str(tmp_path / 'run'))}")
    notes = []
    # no step fits in the limit once one has been timed: it stops after the first, with a checkpoint
    stopped = train(cfg, se.JumpingGoalEnv(), se.Policy(), log=notes.append, time_limit=1e-3)
    assert not stopped.finished and stopped.step == 1
    assert any("before the time limit" in note for note in notes), notes
    assert (tmp_path / "run" / "checkpoints" / "1").is_dir()
    resumed = train(cfg, se.JumpingGoalEnv(), se.Policy(), log=notes.append)
    assert resumed.finished and resumed.step == 4
    assert any("from step 1" in note for note in notes), notes


def test_a_damaged_latest_checkpoint_falls_back_to_the_previous(tmp_path):
    cfg = synthetic_config("grpo.instances_per_step=2", "optim.train_steps=5", "checkpoint_every=1",
                           f"out_dir={json.dumps(str(tmp_path / 'run'))}")
    train(cfg, se.JumpingGoalEnv(), se.Policy(), log=lambda text: None)
    newest = tmp_path / "run" / "checkpoints" / "5"
    for root, _, files in os.walk(newest):
        for name in files:
            if not name.endswith(".json") and "METADATA" not in name:
                with open(os.path.join(root, name), "r+b") as f:
                    f.write(b"\x00garbage" * 64)
    notes = []
    more = synthetic_config("grpo.instances_per_step=2", "optim.train_steps=6", "checkpoint_every=1",
                            f"out_dir={json.dumps(str(tmp_path / 'run'))}")
    result = train(more, se.JumpingGoalEnv(), se.Policy(), log=notes.append)
    assert any("skipping damaged checkpoint" in note and note.rstrip().count("\n") == 0 for note in notes), notes
    assert any("resuming" in note and "from step 4" in note for note in notes), notes
    assert result.finished and result.step == 6


def test_three_non_finite_steps_stop_and_keep_the_last_good_checkpoint(tmp_path):
    out_dir = tmp_path / "run"
    good = synthetic_config("grpo.instances_per_step=2", "optim.train_steps=2", "checkpoint_every=1",
                            f"out_dir={json.dumps(str(out_dir))}")
    train(good, se.JumpingGoalEnv(), se.Policy(), log=lambda text: None)
    before = checkpoint.load_head(str(out_dir), log=lambda text: None)

    notes = []
    more = synthetic_config("grpo.instances_per_step=2", "optim.train_steps=10", "checkpoint_every=1",
                            f"out_dir={json.dumps(str(out_dir))}")
    with pytest.raises(NonFiniteError, match="3 non-finite steps in a row.*last good checkpoint is step 2"):
        train(more, se.JumpingGoalEnv(), se.NanPolicy(), log=notes.append)
    assert sum("update not applied" in note for note in notes) == 3
    after = checkpoint.load_head(str(out_dir), log=lambda text: None)
    assert after.step == 2
    leaves_equal(before.params, after.params)


def test_a_damaged_archive_gets_a_one_line_error(tmp_path):
    archive = tmp_path / "run.tar.gz"
    archive.write_bytes(b"\x1f\x8b this is not a gzip stream")
    with pytest.raises(checkpoint.RunError) as error:
        checkpoint.extract_archive(str(archive), str(tmp_path / "out"))
    assert str(archive) in str(error.value) and "\n" not in str(error.value)
    with pytest.raises(checkpoint.RunError, match="not found"):
        checkpoint.extract_archive(str(tmp_path / "missing.tar.gz"), str(tmp_path / "out"))


def test_an_archive_unpacks_into_a_folder_whose_parent_does_not_exist_yet(tmp_path):
    # a fresh machine has no runs/ yet: --resume-from must create it, not fail in mkdtemp
    archive = tmp_path / "run.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:
        manifest = tmp_path / checkpoint.MANIFEST
        manifest.write_text("{}")
        tar.add(manifest, arcname=checkpoint.MANIFEST)
    out_dir = tmp_path / "runs" / "main_hang_ring"
    checkpoint.extract_archive(str(archive), str(out_dir))
    assert (out_dir / checkpoint.MANIFEST).read_text() == "{}"
    assert [name for name in os.listdir(tmp_path / "runs") if name.startswith(".extract-")] == []
