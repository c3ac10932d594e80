"""Rendering of recorded episodes: a short real hang_ring episode, recorded with
`envs_mjx.render.record_schedule`, rendered on the CPU with mujoco.Renderer and annotated.

The schedule is known in advance: chunks of 5 expert actions, the first executing 3, every later
one 5, so the planner is called at steps 0, 3, 8, 13, 18 of a 20-step episode. One compile
(about 25-50 s on 2 CPU cores), then a few frames.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.render import EpisodeTrace, frame_states, record_schedule, render_trace, select_gl_backend

T, CHUNK, PHASE = 20, 5, 3
REPLANS = [0, 3, 8, 13, 18]


@pytest.fixture(scope="module")
def episode():
    env = envs_mjx.make("hang_ring", episode_length=T)

    def run(key):
        k_reset, k_run = jax.random.split(key)
        state = env.reset(k_reset)
        plan = lambda s, k: env.expert_chunk_from_state(s, k, CHUNK)
        horizon = lambda idx, k: jnp.where(idx == 0, PHASE, CHUNK)  # phase shift: 3, then 5, 5, ...
        return record_schedule(env.step, plan, horizon, state, k_run, CHUNK, T), state

    rec, s0 = jax.device_get(jax.jit(run)(jax.random.PRNGKey(0)))
    trace = EpisodeTrace.from_padded("hang_ring", "phase-3", **rec.as_dict())
    return env, rec, s0, trace


@pytest.fixture(scope="module")
def frames(episode):
    env, _, _, trace = episode
    select_gl_backend()
    return render_trace(env.mj_model, trace, width=160, height=120)


def test_recorder_flags_and_positions(episode):
    env, rec, s0, trace = episode
    assert int(rec.executed_steps) == T and trace.num_steps == T
    assert trace.replan_steps.tolist() == REPLANS
    want_h = np.full(T, CHUNK)
    want_h[:PHASE] = PHASE
    np.testing.assert_array_equal(trace.horizon, want_h)
    np.testing.assert_array_equal(trace.chunk_index, np.searchsorted(REPLANS, np.arange(T), side="right") - 1)
    assert trace.qpos.shape == (T + 1, env.mj_model.nq)
    assert trace.mocap_pos.shape == (T + 1, env.mj_model.nmocap, 3)
    np.testing.assert_array_equal(trace.qpos[0], s0.data.qpos)  # index 0 = after reset
    assert np.abs(trace.qpos[-1] - trace.qpos[0]).max() > 1e-3  # the robot moved


def test_frames_are_not_blank(frames):
    assert frames.shape == (T + 1, 120, 160, 3) and frames.dtype == np.uint8
    assert all(f.astype(float).std() > 10 for f in frames)  # a scene, not a cleared buffer
    assert np.abs(frames[-1].astype(int) - frames[0]).mean() > 0.1  # the arm moves in the image


def test_replan_marks_fall_on_replan_steps(episode, frames):
    from bcp_jax.video import REPLAN_COLOUR, Layout, annotate, marked_states

    _, _, _, trace = episode
    video = annotate(frames, trace, marker_steps=2, hold_frames=3)
    lay = Layout(160, 120, T)
    assert video.shape == (T + 1 + 3, *lay.size, 3)
    orange = np.asarray(REPLAN_COLOUR)
    # border (top-left pixel of the border ring) per state; every lit run starts at a replan
    lit = np.array([(video[s, lay.header, 0] == orange).all() for s in range(T + 1)])
    np.testing.assert_array_equal(lit, marked_states(trace, 2))
    starts = [s for s in range(T + 1) if lit[s] and (s == 0 or not lit[s - 1])]
    assert starts == REPLANS
    # timeline: tick columns in the tick band, the same in every frame
    row = lay.tick_rows[0]
    for f in video[: T + 1]:
        ticks = np.flatnonzero((f[row] == orange).all(-1))
        assert ticks.tolist() == lay.tick_x(np.array(REPLANS)).tolist()
    # held end frames: outcome colour on the border, no replan colour
    assert not (video[-1, lay.header, 0] == orange).all()


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # imageio's reader starts ffmpeg (fork + exec)
def test_side_by_side_and_files(episode, frames, tmp_path):
    import imageio.v2 as imageio

    from bcp_jax.video import REPLAN_COLOUR, Layout, annotate, side_by_side, write_gif, write_mp4

    _, _, _, trace = episode
    a = annotate(frames, trace, hold_frames=2)
    short = a[:5]
    both = side_by_side([a, short], gap=2)
    assert both.shape == (len(a), a.shape[1], 2 * a.shape[2] + 2, 3)
    np.testing.assert_array_equal(both[-1, :, a.shape[2] + 2 :], short[-1])  # held last frame
    gif = write_gif(str(tmp_path / "e.gif"), a[:: 2], fps=25)
    mp4 = write_mp4(str(tmp_path / "e.mp4"), a, fps=50)
    assert os.path.getsize(gif) > 0 and os.path.getsize(mp4) > 0
    assert imageio.get_reader(mp4).count_frames() == len(a)
    g = imageio.mimread(gif)
    assert 2 <= len(g) <= len(a[::2]) and g[0].shape[:2] == a.shape[1:3]
    lay = Layout(160, 120, T)
    assert tuple(g[0][lay.header, 0, :3]) == REPLAN_COLOUR  # the one GIF palette keeps the mark exact


def test_frame_states_include_the_last_state():
    assert frame_states(20, 2) == list(range(0, 21, 2))
    assert frame_states(21, 2) == list(range(0, 21, 2)) + [21]


def test_backend_failure_says_what_to_install():
    with pytest.raises(RuntimeError, match="libosmesa6"):
        select_gl_backend(candidates=("no_such_backend",), timeout=30)


def test_trace_from_chunks_keeps_the_executed_steps_in_order():
    # 3 decisions of H=4: horizons 2, 4, 3, the episode ends (done) after 1 step of the third
    D, H, nq = 3, 4, 2
    executed = np.zeros((D, H), bool)
    executed[0, :2] = executed[1, :4] = executed[2, :1] = True
    step_id = np.arange(D * H, dtype=float).reshape(D, H)  # a position that names its slot
    qpos = np.stack([step_id, -step_id], -1)
    tr = EpisodeTrace.from_chunks(
        "hang_ring", "x", qpos0=np.full(nq, -1.0), mocap_pos0=np.zeros((1, 3)), mocap_quat0=np.zeros((1, 4)),
        qpos=qpos, mocap_pos=np.zeros((D, H, 1, 3)), mocap_quat=np.zeros((D, H, 1, 4)),
        executed=executed, horizon=np.array([2, 4, 3]), success=1.0,
    )
    assert tr.num_steps == 7 and tr.success
    assert tr.qpos[:, 0].tolist() == [-1, 0, 1, 4, 5, 6, 7, 8]
    assert tr.replan_steps.tolist() == [0, 2, 6]
    assert tr.chunk_index.tolist() == [0, 0, 1, 1, 1, 1, 2]
    assert tr.horizon.tolist() == [2, 2, 4, 4, 4, 4, 3]
