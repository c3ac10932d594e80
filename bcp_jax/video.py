"""Episode videos with the replanning boundaries marked: overlays, side-by-side, files.

Frames come from `envs_mjx.render` (MuJoCo's offscreen renderer replaying an `EpisodeTrace`).
Each annotated frame is laid out as

    +--------------------------------+
    | task · strategy                |  header: two text lines
    | step t  chunk c  H=h           |
    | +----------------------------+ |  border: REPLAN_COLOUR for `marker_steps` control steps
    | |          image             | |          from every replan, else BORDER_IDLE
    | +----------------------------+ |
    | ' '   '    '  ' ' ===>         |  timeline: a tick per replan (top band), progress (bottom band)
    +--------------------------------+

and the last frame is held (`hold_s`) with a SUCCESS / FAILURE banner. Frame j shows state
`min(j * frame_step, T)` (state 0 = after reset); a replan at step t (a chunk planned from state t)
lights the border on states t .. t + marker_steps - 1, cut one state before the next replan
(`marked_states`). "chunk c" counts chunks from 1; "H=h" is the horizon chosen for it.

    write_episode_videos("out/videos", env.mj_model, [trace_fixed, trace_bcp], stem="hang_ring_ep0")

writes `<stem>_<strategy>.mp4/.gif` per trace and `<stem>_side_by_side.mp4/.gif`. Files through
imageio (MP4: imageio-ffmpeg's ffmpeg, libx264) and Pillow (GIF: one palette, frame deltas).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import re
import warnings
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from envs_mjx.render import CameraSpec, EpisodeRenderer, EpisodeTrace, frame_states

REPLAN_COLOUR = (255, 140, 0)
BORDER_IDLE = (45, 45, 45)
HEADER_BG = (20, 20, 20)
TEXT = (235, 235, 235)
STRIP_BG = (60, 60, 60)
PROGRESS = (120, 120, 120)
CURSOR = (255, 255, 255)
SUCCESS_COLOUR = (40, 170, 60)
FAILURE_COLOUR = (200, 40, 40)
SEPARATOR = (0, 0, 0)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Pixel geometry of an annotated frame around a `width` x `height` image."""

    width: int
    height: int
    timeline_steps: int  # control steps the timeline spans (same for videos shown side by side)

    @property
    def font_size(self) -> int:
        return max(9, round(self.width / 16))

    @property
    def header(self) -> int:
        return 2 * (self.font_size + 2) + 4

    @property
    def border(self) -> int:
        return max(3, self.width // 40)

    @property
    def strip(self) -> int:
        return max(10, self.height // 10)

    @property
    def tick_rows(self) -> tuple[int, int]:
        """Rows [start, stop) of the tick band of the timeline."""
        y0 = self.strip_top
        return y0, y0 + (self.strip * 3) // 5

    @property
    def image_top(self) -> int:
        return self.header + self.border

    @property
    def strip_top(self) -> int:
        return self.header + 2 * self.border + self.height

    @property
    def size(self) -> tuple[int, int]:
        """(rows, cols) of the annotated frame."""
        return self.strip_top + self.strip, self.width + 2 * self.border

    @property
    def tick_width(self) -> int:
        return 1 + self.width // 320

    def tick_x(self, step) -> np.ndarray:
        """Column of control step `step` (0..timeline_steps) on the timeline, aligned with the image."""
        n = max(self.timeline_steps, 1)
        return self.border + np.round(np.minimum(step, n) * (self.width - 1) / n).astype(int)


@functools.lru_cache(maxsize=8)
def _font(size: int):
    try:
        return ImageFont.load_default(size=size)  # Pillow >= 10.1 with FreeType
    except (TypeError, OSError, ImportError):
        return ImageFont.load_default()


def marked_states(trace: EpisodeTrace, marker_steps: int = 6) -> np.ndarray:
    """(T+1,) bool: the states whose frame carries the replan border.

    A replan at step t lights states t .. t + marker_steps - 1, cut one state before the next
    replan (so back-to-back replans stay apart: every lit run starts at a replan).
    """
    marked = np.zeros(trace.num_steps + 1, bool)
    steps = trace.replan_steps
    for k, t in enumerate(steps):
        gap = steps[k + 1] - t if k + 1 < len(steps) else marker_steps + 1
        marked[t : t + min(marker_steps, max(1, gap - 1))] = True
    return marked


def annotate(
    frames: np.ndarray,
    trace: EpisodeTrace,
    *,
    frame_step: int = 1,
    timeline_steps: int | None = None,
    marker_steps: int = 6,
    hold_frames: int = 50,
) -> np.ndarray:
    """Draws header, replan border and timeline on `frames` and appends the held end frame.

    Args:
      frames: (n, H, W, 3) uint8, frame j = state min(j * frame_step, T) of `trace`
        (`EpisodeRenderer.render(trace, frame_step)`, `envs_mjx.render.frame_states`).
      trace: the episode the frames show.
      frame_step: control steps between frames.
      timeline_steps: steps the timeline spans (default: the trace's T); give videos that will be
        shown side by side the same value (e.g. the task's episode_length).
      marker_steps: control steps the border stays lit after each replan.
      hold_frames: copies of the last frame with the success / failure banner.
    Returns:
      (n + hold_frames, *Layout.size, 3) uint8.
    """
    n, H, W, _ = frames.shape
    T = trace.num_steps
    lay = Layout(W, H, timeline_steps if timeline_steps is not None else T)
    font = _font(lay.font_size)
    rows, cols = lay.size
    marked = marked_states(trace, marker_steps)
    ticks = lay.tick_x(trace.replan_steps)
    t0, t1 = lay.tick_rows
    outcome = SUCCESS_COLOUR if trace.success else FAILURE_COLOUR

    base = np.zeros((rows, cols, 3), np.uint8)
    base[: lay.header] = HEADER_BG
    base[lay.strip_top :] = STRIP_BG
    for x in ticks:
        base[t0:t1, x : x + lay.tick_width] = REPLAN_COLOUR

    out = []
    for j in range(n):
        s = min(j * frame_step, T)
        img = base.copy()
        img[lay.header : lay.strip_top] = REPLAN_COLOUR if marked[s] else BORDER_IDLE
        img[lay.image_top : lay.image_top + H, lay.border : lay.border + W] = frames[j]
        x = int(lay.tick_x(s))
        img[t1:, lay.border : x + 1] = PROGRESS
        img[t1:, x : x + lay.tick_width] = CURSOR
        pil = Image.fromarray(img)
        draw = ImageDraw.Draw(pil)
        draw.text((lay.border, 2), f"{trace.task} · {trace.strategy}", fill=TEXT, font=font)
        fields = [f"step {s}"]
        if T:
            k = min(s, T - 1)
            fields += [f"chunk {trace.chunk_index[k] + 1}", f"H={trace.horizon[k]}"]
        for x_frac, text in zip((0.0, 0.42, 0.75), fields):  # fixed columns: the text does not jump
            draw.text((lay.border + round(x_frac * W), 2 + lay.font_size + 2), text, fill=TEXT, font=font)
        out.append(np.asarray(pil))

    if hold_frames > 0:
        end = out[-1].copy()
        end[lay.header : lay.strip_top] = outcome
        end[lay.image_top : lay.image_top + H, lay.border : lay.border + W] = frames[-1]
        pil = Image.fromarray(end)
        draw = ImageDraw.Draw(pil)
        band = lay.font_size + 8  # across the top of the image: the scene's middle stays visible
        yc = lay.image_top + band // 2
        draw.rectangle([lay.border, yc - band // 2, lay.border + W - 1, yc + band // 2], fill=outcome)
        label = "SUCCESS" if trace.success else "FAILURE"
        tw = draw.textlength(label, font=font)
        draw.text((lay.border + (W - tw) / 2, yc - lay.font_size // 2 - 1), label, fill=(255, 255, 255), font=font)
        end = np.asarray(pil)
        out.extend([end] * hold_frames)
    return np.stack(out)


def side_by_side(videos: Sequence[np.ndarray], gap: int = 2) -> np.ndarray:
    """(N, H, sum W + gaps, 3): videos next to each other; a shorter one holds its last frame, a
    lower one is padded at the bottom."""
    n = max(len(v) for v in videos)
    h = max(v.shape[1] for v in videos)
    parts = []
    for i, v in enumerate(videos):
        if len(v) < n:
            v = np.concatenate([v, np.repeat(v[-1:], n - len(v), 0)])
        if v.shape[1] < h:
            v = np.concatenate([v, np.zeros((n, h - v.shape[1], v.shape[2], 3), v.dtype)], 1)
        if i:
            parts.append(np.broadcast_to(np.asarray(SEPARATOR, v.dtype), (n, h, gap, 3)))
        parts.append(v)
    return np.concatenate(parts, 2)


def _even(frames: np.ndarray) -> np.ndarray:
    """Pads to even height and width (yuv420p needs them)."""
    _, h, w, _ = frames.shape
    return np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def write_mp4(path: str, frames: np.ndarray, fps: float = 50) -> str:
    """H.264 MP4 (yuv420p) through imageio-ffmpeg."""
    import imageio.v2 as imageio

    with warnings.catch_warnings():
        # JAX warns on any fork; subprocess starts ffmpeg with fork + exec in C, which runs no
        # Python (and takes no JAX lock) in the child.
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        with imageio.get_writer(
            path, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=1, quality=7
        ) as w:
            for f in _even(frames):
                w.append_data(f)
    return path


UI_COLOURS = (REPLAN_COLOUR, BORDER_IDLE, HEADER_BG, TEXT, STRIP_BG, PROGRESS, CURSOR, SUCCESS_COLOUR, FAILURE_COLOUR, SEPARATOR, (255, 255, 255))


def _rgb_key(x: np.ndarray) -> np.ndarray:
    x = x.astype(np.int32)
    return (x[..., 0] << 16) | (x[..., 1] << 8) | x[..., 2]


def palettize(frames: np.ndarray, scene_colors: int = 96) -> list[Image.Image]:
    """Mode-P frames sharing one palette: the overlay colours (`UI_COLOURS`) exactly, then
    `scene_colors` colours from an octree quantization of the other pixels (median cut spends
    them on the floor's shading and greys out small coloured objects). Pixels of an overlay colour
    map to it; all others only to the scene colours, so the scene never borrows the replan orange."""
    ui = np.asarray(UI_COLOURS, np.uint8)
    ui_keys = _rgb_key(ui)
    scene_colors = min(scene_colors, 256 - len(ui))
    sample = frames[:: max(1, len(frames) // 16)].reshape(-1, 3)
    sample = sample[~np.isin(_rgb_key(sample), ui_keys)]
    if len(sample) == 0:
        sample = np.zeros((1, 3), np.uint8)
    scene = Image.fromarray(sample[None]).quantize(colors=scene_colors, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    n_scene = len(scene.getpalette()) // 3
    palette = [int(c) for c in ui.reshape(-1)] + scene.getpalette()[: 3 * n_scene]
    palette += [0] * (768 - len(palette))
    out = []
    for f in frames:
        idx = np.asarray(Image.fromarray(f).quantize(palette=scene, dither=Image.Dither.NONE), np.uint8) + len(ui)
        keys = _rgb_key(f)
        for i, k in enumerate(ui_keys):
            idx[keys == k] = i
        im = Image.frombytes("P", (idx.shape[1], idx.shape[0]), idx.tobytes())
        im.putpalette(palette)
        out.append(im)
    return out


def write_gif(path: str, frames: np.ndarray, fps: float = 25, scene_colors: int = 96) -> str:
    """Looping GIF through Pillow (the library imageio uses for GIFs), with one palette for all
    frames (`palettize`) and no dithering, so unchanged pixels stay identical between frames and
    Pillow's optimizer stores only what changed (2-3x smaller than per-frame palettes)."""
    ims = palettize(frames, scene_colors)
    ims[0].save(path, format="GIF", save_all=True, append_images=ims[1:], duration=round(1000 / fps), loop=0, optimize=True)
    return path


def resize(frames: np.ndarray, width: int, height: int) -> np.ndarray:
    """Downscales raw frames (before annotation, so the text is drawn at the final size)."""
    if frames.shape[1:3] == (height, width):
        return frames
    return np.stack([np.asarray(Image.fromarray(f).resize((width, height), Image.Resampling.LANCZOS)) for f in frames])


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_") or "episode"


def write_episode_videos(
    out_dir: str,
    mj_model,
    traces: Sequence[EpisodeTrace],
    *,
    stem: str,
    width: int = 320,
    height: int = 240,
    fps: float = 50,
    gif_width: int = 160,
    gif_height: int = 120,
    gif_frame_step: int = 2,
    gif_fps: float | None = None,
    timeline_steps: int | None = None,
    marker_steps: int = 6,
    hold_s: float = 1.0,
    mp4: bool = True,
    gif: bool = True,
    per_strategy: bool = True,
    camera: CameraSpec | None = None,
) -> dict[str, str]:
    """Renders one instance under several strategies and writes its videos.

    Writes `<stem>_<strategy>.{mp4,gif}` for every trace (if `per_strategy`) and, with two or
    more traces, `<stem>_side_by_side.{mp4,gif}` in the order given. MP4: every control step at
    `fps` (50 = real time at ctrl_dt 0.02); GIF: every `gif_frame_step`-th step, `gif_width` x
    `gif_height`, at `gif_fps` (default: real time). `timeline_steps` defaults to the longest
    trace. Returns {label: path}.
    """
    if len({t.task for t in traces}) > 1:
        raise ValueError(f"traces of different tasks: {sorted({t.task for t in traces})}")
    os.makedirs(out_dir, exist_ok=True)
    timeline = timeline_steps or max(t.num_steps for t in traces)
    gif_fps = gif_fps or fps / gif_frame_step
    with EpisodeRenderer(mj_model, width, height, camera) as r:
        raw = [r.render(t) for t in traces]
    made: dict[str, str] = {}
    jobs = []
    if mp4:
        vids = [annotate(f, t, timeline_steps=timeline, marker_steps=marker_steps, hold_frames=round(hold_s * fps)) for f, t in zip(raw, traces)]
        jobs.append(("mp4", vids, lambda p, v: write_mp4(p, v, fps)))
    if gif:
        hold = round(hold_s * gif_fps)
        vids = [
            annotate(
                resize(f[frame_states(t.num_steps, gif_frame_step)], gif_width, gif_height),
                t,
                frame_step=gif_frame_step,
                timeline_steps=timeline,
                marker_steps=marker_steps,
                hold_frames=hold,
            )
            for f, t in zip(raw, traces)
        ]
        jobs.append(("gif", vids, lambda p, v: write_gif(p, v, gif_fps)))
    for ext, vids, write in jobs:
        if per_strategy or len(traces) == 1:
            for t, v in zip(traces, vids):
                made[f"{t.strategy}.{ext}"] = write(os.path.join(out_dir, f"{stem}_{_slug(t.strategy)}.{ext}"), v)
        if len(traces) > 1:
            made[f"side_by_side.{ext}"] = write(os.path.join(out_dir, f"{stem}_side_by_side.{ext}"), side_by_side(vids))
    return made
