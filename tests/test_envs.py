"""Tests of the MJX task suite (envs_mjx). Real MJX physics, few envs, shared compiled functions.

place_pad runs through the session fixtures of conftest.py (rollouts, determinism, the expert);
every other task is compiled once, as a reset plus two expert steps (about 25 s each on 2 CPU
cores); success predicates and keyframes are checked on constructed states (kinematics only).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

import envs_mjx
from envs_mjx.expert import plan_keyframes


@pytest.fixture(scope="session")
def clean_envs(env_place_pad):
    """Every task in the clean setting (place_pad: conftest.py's instance)."""
    return {t: env_place_pad if t == "place_pad" else envs_mjx.make(t) for t in envs_mjx.list_tasks()}


# ---------------------------------------------------------------- registry
def test_registry_lists_six_tasks_and_limits():
    tasks = envs_mjx.list_tasks()
    assert len(tasks) >= 6
    for t in tasks:
        cfg = envs_mjx.default_config(t)
        assert cfg.episode_length <= envs_mjx.MAX_EPISODE_LENGTH
        assert cfg.ctrl_dt == pytest.approx(0.02) and 4 <= cfg.n_substeps <= 5


def test_registry_errors_name_what_is_allowed():
    with pytest.raises(ValueError, match="place_pad"):
        envs_mjx.make("no_such_task")
    with pytest.raises(ValueError, match="randomized"):
        envs_mjx.make("place_pad", setting="dirty")
    with pytest.raises(ValueError, match="occlusion_radius"):
        envs_mjx.make("place_pad", occlusion_radiuss=0.1)
    with pytest.raises(ValueError, match="episode_length"):
        envs_mjx.make("place_pad", episode_length=601)


def test_model_uses_primitive_collision_geoms_and_solver_settings(clean_envs):
    import mujoco

    for env in clean_envs.values():
        m = env.mj_model
        assert m.opt.iterations == 5 and m.opt.ls_iterations == 8
        assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
        colliding = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
        prim = {mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE}
        assert all(int(g) in {int(p) for p in prim} for g in m.geom_type[colliding])


# ---------------------------------------------------------------- reset / step
@pytest.fixture(scope="module")
def rollout_pair(env_place_pad_fns):
    """Two identical 5-step runs from the same keys (determinism) with expert actions."""
    f = env_place_pad_fns
    keys = jax.random.split(jax.random.PRNGKey(3), 2)

    def run():
        s = f["reset"](keys)
        states = [s]
        for _ in range(5):
            s = f["step"](s, f["expert"](s))
            states.append(s)
        return states

    return run(), run()


def test_reset_obs_matches_spec(env_place_pad_fns):
    s = env_place_pad_fns["reset"](jax.random.split(jax.random.PRNGKey(0), 2))
    for k, spec in envs_mjx.OBS_SPEC.items():
        assert s.obs[k].shape == (2,) + spec.shape, k
        assert s.obs[k].dtype == spec.dtype, k
    assert s.done.shape == (2,) and s.reward.shape == (2,)
    assert s.info["step"].dtype == jnp.int32 and np.all(np.asarray(s.info["step"]) == 0)
    assert np.all(np.asarray(s.obs["task_id"]) == envs_mjx.list_tasks().index("place_pad"))
    assert np.asarray(s.obs["object_mask"])[0].tolist() == [True, True, False, False]


def test_step_shapes_and_counters(rollout_pair):
    states, _ = rollout_pair
    s = states[-1]
    assert np.all(np.asarray(s.info["step"]) == 5)
    assert s.obs["proprio"].shape == (2, envs_mjx.PROPRIO_DIM)
    assert np.all(np.isfinite(np.asarray(s.obs["objects"])))
    assert s.metrics["success"].dtype == jnp.float32


def test_same_key_bit_identical(rollout_pair):
    a, b = rollout_pair
    for sa, sb in zip(a, b):
        for x, y in zip(jax.tree.leaves(sa), jax.tree.leaves(sb)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # different keys give different instances
    assert not np.allclose(np.asarray(a[0].data.qpos[0]), np.asarray(a[0].data.qpos[1]))


def test_observation_noise_is_resampled_each_step(rollout_pair):
    states, _ = rollout_pair
    pad0 = np.asarray(states[0].obs["objects"][0, 1, :3])
    pad1 = np.asarray(states[1].obs["objects"][0, 1, :3])
    assert not np.allclose(pad0, pad1)  # the pad does not move; its estimate does


def test_step_freezes_after_done(env_place_pad_fns, rollout_pair):
    states, _ = rollout_pair
    s = states[-1].replace(done=jnp.ones((2,)))
    s2 = env_place_pad_fns["step"](s, jnp.zeros((2, 5)))
    for x, y in zip(jax.tree.leaves(s), jax.tree.leaves(s2)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_expert_succeeds_closed_loop(env_place_pad, env_place_pad_fns):
    f = env_place_pad_fns
    s = f["reset"](jax.random.split(jax.random.PRNGKey(11), 2))
    for _ in range(env_place_pad.episode_length):
        s = f["step"](s, f["expert"](s))
        if np.all(np.asarray(s.done) > 0):
            break
    assert np.all(np.asarray(s.metrics["success"]) == 1.0)
    assert np.all(np.asarray(s.info["step"]) < env_place_pad.episode_length)


def _reset_and_two_steps(env, place_pad_fns):
    """States after a reset and after two expert steps, 2 envs: one compile (place_pad: none)."""
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    if env.name == "place_pad":  # the compiled functions of conftest.py, used above
        f = place_pad_fns
        s0 = s = f["reset"](keys)
        for _ in range(2):
            s = f["step"](s, f["expert"](s))
        return s0, s

    def episode(key):
        s0 = env.reset(key)
        s2, _ = jax.lax.scan(lambda s, _: (env.step(s, env.expert_action(s)), None), s0, None, length=2)
        return s0, s2

    return jax.jit(jax.vmap(episode))(keys)


def test_obs_spec_is_the_documented_layout():
    """OBS_SPEC comes from `jax.eval_shape` of a reset; it pins the layout of docs/ENVS.md."""
    f32, i32 = jnp.float32, jnp.int32
    assert envs_mjx.OBS_SPEC == {
        "proprio": jax.ShapeDtypeStruct((envs_mjx.PROPRIO_DIM,), f32),
        "objects": jax.ShapeDtypeStruct((envs_mjx.MAX_OBJECTS, envs_mjx.OBJECT_DIM), f32),
        "object_type": jax.ShapeDtypeStruct((envs_mjx.MAX_OBJECTS,), i32),
        "object_mask": jax.ShapeDtypeStruct((envs_mjx.MAX_OBJECTS,), jnp.bool_),
        "task_id": jax.ShapeDtypeStruct((), i32),
    }
    assert list(envs_mjx.OBS_SPEC) == ["proprio", "objects", "object_type", "object_mask", "task_id"]
    assert envs_mjx.obs_spec() is envs_mjx.OBS_SPEC  # computed once


@pytest.mark.parametrize("task", envs_mjx.list_tasks())
def test_every_task_resets_and_steps(task, clean_envs, env_place_pad_fns):
    env = clean_envs[task]
    s0, s2 = _reset_and_two_steps(env, env_place_pad_fns)
    for k, spec in envs_mjx.OBS_SPEC.items():
        assert s2.obs[k].shape == (2,) + spec.shape and s2.obs[k].dtype == spec.dtype, k
    assert np.all(np.asarray(s2.info["step"]) == 2) and np.all(np.asarray(s2.metrics["steps"]) == 2)
    assert np.all(np.asarray(s2.done) == 0) and np.all(np.asarray(s2.metrics["success"]) == 0)
    assert np.all(np.asarray(s2.obs["task_id"]) == envs_mjx.list_tasks().index(task))
    assert np.all(np.asarray(s2.obs["object_mask"]).sum(-1) == len(env.objects))
    for x in (s2.obs["proprio"], s2.obs["objects"], s2.data.qpos, s2.data.qvel):
        assert np.all(np.isfinite(np.asarray(x)))
    assert not np.array_equal(np.asarray(s0.data.qpos), np.asarray(s2.data.qpos))  # physics ran
    np.testing.assert_array_equal(np.asarray(s2.obs["proprio"][:, 6:11]), np.asarray(s2.info["last_action"]))


def test_episode_length_is_a_class_attribute_of_the_task(clean_envs):
    for t, env in clean_envs.items():
        assert env.episode_length == type(env).default_episode_length == envs_mjx.default_config(t).episode_length
    assert envs_mjx.make("place_pad", episode_length=40).episode_length == 40


# ---------------------------------------------------------------- noise model
def _kinematic_data(env, tcp_xyz, free=None):
    """Data with the gripper at tcp_xyz (and free bodies at given positions), kinematics only."""
    m = env.mj_model
    d = mjx.make_data(m, impl="jax")
    qpos = d.qpos.at[env._robot_qadr[:3]].set(jnp.asarray(tcp_xyz))
    for body, pos in (free or {}).items():
        a = env._free_qadr[body]
        qpos = qpos.at[a : a + 3].set(jnp.asarray(pos)).at[a + 3 : a + 7].set(jnp.array([1.0, 0, 0, 0]))
    return d.replace(qpos=qpos)


def test_noise_grows_with_distance_and_in_occlusion(env_place_pad):
    env = env_place_pad
    info = {"step": jnp.asarray(0), "last_action": jnp.zeros(5)}
    cube = jnp.array([0.1, 0.0, 0.02])

    @jax.jit
    def estimate_std(tcp):
        d = mjx.kinematics(env.mjx_model, _kinematic_data(env, tcp, {"cube": cube}))
        keys = jax.random.split(jax.random.PRNGKey(0), 4000)
        obs = jax.vmap(lambda k: env._get_obs(d, info, k))(keys)
        return jnp.std(obs["objects"][:, 0, 0])

    far = float(estimate_std(jnp.array([-0.2, 0.0, 0.3])))
    mid = float(estimate_std(jnp.array([0.1, 0.0, 0.12])))  # 10 cm above: outside occlusion
    near = float(estimate_std(jnp.array([0.1, 0.0, 0.026])))  # at the grasp: occluded
    cfg = env.config
    d_far = float(np.linalg.norm(np.array([-0.3, 0.0, 0.28])))
    assert far == pytest.approx(cfg.obs_pos_sigma0 + cfg.obs_pos_slope * d_far, rel=0.1)
    assert mid == pytest.approx(cfg.obs_pos_sigma0 + cfg.obs_pos_slope * 0.1, rel=0.1)
    assert far > mid and near > mid
    assert near == pytest.approx(cfg.obs_pos_sigma0 + cfg.occlusion_pos_sigma, rel=0.1)


def test_noise_is_configurable():
    env = envs_mjx.make("place_pad", obs_pos_sigma0=0.0, obs_pos_slope=0.0, occlusion_pos_sigma=0.0,
                        obs_yaw_sigma0=0.0, obs_yaw_slope=0.0, occlusion_yaw_sigma=0.0)
    info = {"step": jnp.asarray(0), "last_action": jnp.zeros(5)}
    d = jax.jit(lambda: mjx.kinematics(env.mjx_model, _kinematic_data(env, jnp.array([0.0, 0.0, 0.2]))))()
    noisy = env._get_obs(d, info, jax.random.PRNGKey(1))
    clean = env._get_obs(d, info, None)
    np.testing.assert_allclose(np.asarray(noisy["objects"]), np.asarray(clean["objects"]), atol=1e-6)


# ---------------------------------------------------------------- success predicates
def _constructed(env, free, info_extra=None, tcp=(0.0, 0.0, 0.2), fingers=0.0, mocap=None):
    d = _kinematic_data(env, tcp, free)
    d = d.replace(qpos=d.qpos.at[env._finger_qadr].set(fingers))
    for body, pos in (mocap or {}).items():
        d = d.replace(mocap_pos=d.mocap_pos.at[env._mocap_id[body]].set(jnp.asarray(pos)))
    d = jax.jit(mjx.kinematics)(env.mjx_model, d)
    info = {"step": jnp.asarray(100)}
    info.update(info_extra or {})
    return bool(env._success(d, info))


@pytest.mark.parametrize(
    "task, free_ok, free_bad, mocap",
    [
        ("place_pad", {"cube": (0.1, 0.05, 0.02)}, {"cube": (0.13, 0.05, 0.02)}, {"pad": (0.1, 0.05, 0.0)}),
        ("stack_blocks", {"cube": (0.1, 0.0, 0.06), "base": (0.1, 0.0, 0.02)},
         {"cube": (0.125, 0.0, 0.06), "base": (0.1, 0.0, 0.02)}, {}),
        ("peg_insert", {"peg": (0.1, 0.0, 0.04)}, {"peg": (0.1, 0.0, 0.07)}, {"socket": (0.1, 0.0, 0.0)}),
        ("put_in_basket", {"ball": (0.1, 0.0, 0.02)}, {"ball": (0.14, 0.0, 0.02)}, {"basket": (0.1, 0.0, 0.0)}),
        ("hang_ring", {"ring": (0.1, 0.0, 0.0065)}, {"ring": (0.1, 0.0, 0.1)}, {"post": (0.1, 0.0, 0.0)}),
        # the post touching the opening's inner edge (ring centre 2.0 cm off along a side) is hung; a
        # post outside the opening (2.5 cm off) is not
        ("hang_ring", {"ring": (0.12, 0.0, 0.0065)}, {"ring": (0.125, 0.0, 0.0065)}, {"post": (0.1, 0.0, 0.0)}),
    ],
)
def test_success_predicates_on_constructed_states(task, free_ok, free_bad, mocap, clean_envs):
    env = clean_envs[task]
    assert _constructed(env, free_ok, mocap=mocap)
    assert not _constructed(env, free_bad, mocap=mocap)
    # still holding (fingers closed) is not a success
    assert not _constructed(env, free_ok, mocap=mocap, fingers=0.03)


def test_press_buttons_success_needs_both_in_order(clean_envs):
    env = clean_envs["press_buttons"]
    t, f = jnp.asarray(True), jnp.asarray(False)
    assert _constructed(env, {}, {"pressed": jnp.stack([t, t]), "wrong_order": f})
    assert not _constructed(env, {}, {"pressed": jnp.stack([t, f]), "wrong_order": f})
    assert not _constructed(env, {}, {"pressed": jnp.stack([t, t]), "wrong_order": t})


# ---------------------------------------------------------------- randomized setting
def test_randomized_differs_from_clean():
    clean = envs_mjx.make("place_pad", "clean")
    rand = envs_mjx.make("place_pad", "randomized")
    key = jax.random.PRNGKey(5)
    sc = jax.jit(clean.reset)(key)
    sr = jax.jit(rand.reset)(key)
    assert np.asarray(sr.obs["object_mask"]).sum() == 4  # two distractors
    assert np.asarray(sc.obs["object_mask"]).sum() == 2
    m0 = clean.mj_model.body_mass[clean._body_id["cube"]]
    assert float(sr.info["body_mass"][rand._body_id["cube"]]) != pytest.approx(m0)
    assert rand.config.obs_pos_slope > clean.config.obs_pos_slope
    assert rand.config.disturb_prob > 0 and clean.config.disturb_prob == 0


def test_knock_moves_the_object_and_leaves_it_standing():
    """The randomized disturbance moves the main object by disturb_shift and leaves it at rest:
    a knocked peg stays upright (a velocity kick used to tip it over)."""
    env = envs_mjx.make("peg_insert", "randomized", disturb_prob=1.0, disturb_start=2, disturb_end=3)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    state = reset(jax.random.PRNGKey(3))
    home = jnp.concatenate([jnp.asarray(env.home, jnp.float32), jnp.zeros(2)])
    peg = lambda st: np.asarray(env._pos(st.data, "peg"))
    for _ in range(2):
        state = step(state, home)
    before = peg(state)
    state = step(state, home)  # the knock happens at step 2
    shift = np.asarray(state.info["disturb_shift"])
    lo, hi = env.config.disturb_shift
    assert int(state.info["disturb_step"]) == 2 and lo - 1e-6 <= np.linalg.norm(shift) <= hi + 1e-6
    np.testing.assert_allclose(peg(state)[:2] - before[:2], shift, atol=2e-3)
    speed = np.linalg.norm(np.asarray(state.data.qvel[env._free_dadr["peg"] : env._free_dadr["peg"] + 3]))
    assert speed < 0.02  # left at rest (the old kick gave it 0.3-0.7 m/s)
    for _ in range(25):
        state = step(state, home)
    # standing: the 8 cm peg's centre stays at 4 cm (a tipped peg lies with its centre at 1.2 cm)
    assert abs(peg(state)[2] - before[2]) < 2e-3
    np.testing.assert_allclose(peg(state)[:2] - before[:2], shift, atol=3e-3)  # and it stayed there


# ---------------------------------------------------------------- experts and chunking
def test_plan_keyframes_is_consistent_under_replanning():
    times = np.array([0, 10, 30])
    kfs = jnp.array([[0.0, 0, 0.2, 0, 0], [0.1, 0, 0.1, 0, 1], [0.2, 0.1, 0.1, 0.5, 1]])
    full = plan_keyframes(jnp.asarray(0), times, kfs, kfs[0], 40)
    last = kfs[0]
    for t in range(40):  # replanning every step with the same keyframes reproduces the plan
        a = plan_keyframes(jnp.asarray(t), times, kfs, last, 1)[0]
        np.testing.assert_allclose(np.asarray(a), np.asarray(full[t]), atol=1e-5)
        last = a
    np.testing.assert_allclose(np.asarray(full[9]), np.asarray(kfs[1]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(full[29]), np.asarray(kfs[2]), atol=1e-6)


def test_expert_chunk_timing_is_instance_independent(clean_envs):
    """Keyframe times are constants of the task: two instances reach their grasp at one step."""
    for env in clean_envs.values():
        assert tuple(env.kf_times) == tuple(type(env).kf_times)
        assert max(env.kf_times) < env.episode_length


def test_critical_stages_match_the_envs_doc():
    # docs/ENVS.md's task table states the critical stages in steps; the code derives them from
    # kf_times (eval.py records them, the results' horizons-by-time figure shades them)
    import os
    import re

    from envs_mjx.tasks import TASKS

    doc = open(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "ENVS.md")).read()
    for name, cls in TASKS.items():
        (row,) = [line for line in doc.splitlines() if line.startswith(f"| `{name}` |")]
        stages = tuple((int(a), int(b)) for a, b in re.findall(r"(\d+)–(\d+)", row.split(" | ")[3]))
        assert cls.critical_stages() == stages, name
