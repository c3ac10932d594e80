"""Render a short gallery of the expert chunker into docs/media/.

For every task, one instance is run twice by the expert chunker (H = 50 actions planned from the
noisy observation, docs/PHASE_GAP.md): at fixed-50 and at the task's best phase (first chunk phi
actions, every later one 50), recorded with `envs_mjx.render.record_schedule` (one flat scan, the
positions per step pulled to the host once) and rendered with MuJoCo's offscreen renderer. Writes

    docs/media/<task>.gif               fixed-50 | phase-phi, side by side
    docs/media/hang_ring_fixed-50.gif   hang_ring at fixed-50 alone (for the README)
    docs/media/gallery.json             instance, phases and where they came from, outcomes
    docs/media/README.md                the GIFs with captions, from gallery.json

The best phase per task comes from, in this order: `--phase` (one phi for all tasks, or
`task=phi,...`), `--sweep-json` (the `--out` file of scripts/phase_sweep_expert.py), such a file
under docs/results/, else the "Upper (phi)" column of docs/PHASE_GAP.md (the documented default).
The instance: with `--search K` the first of instances 0..K-1 (same keys as
scripts/phase_sweep_expert.py --seed) where the best phase succeeds and fixed-50 fails, else the
first where they differ, else instance 0; gallery.json says which was taken and why (an
illustration of the effect, not a success rate).

    MUJOCO_GL=osmesa python scripts/render_gallery.py            # 4-8 min on 2 CPU cores
    python scripts/render_gallery.py --tasks hang_ring --search 0 --out /tmp/gallery --mp4
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

import envs_mjx  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
CHUNK = 50  # H = E of the expert chunker's phase sweep


def phases_from_arg(text: str, tasks) -> dict[str, int]:
    if "=" not in text:
        return {t: int(text) for t in tasks}
    out = dict((k.strip(), int(v)) for k, v in (kv.split("=") for kv in text.split(",") if kv))
    missing = sorted(set(tasks) - set(out))
    if missing:
        raise SystemExit(f"--phase names no phase for {missing}")
    return out


def phases_from_sweep_json(path: str) -> dict[str, int]:
    """{task: best_phase} from scripts/phase_sweep_expert.py's --out file ({} if not that format)."""
    with open(path) as f:
        d = json.load(f)
    res = d.get("results") if isinstance(d, dict) else None
    if not isinstance(res, dict):
        return {}
    return {t: int(r["best_phase"]) for t, r in res.items() if isinstance(r, dict) and "best_phase" in r}


def phases_from_phase_gap_md(path: str) -> dict[str, int]:
    """{task: phi} from the "Upper (phi)" column of docs/PHASE_GAP.md's result table."""
    out = {}
    col = None
    with open(path) as f:
        for line in f:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if line.startswith("| task") and any(c.startswith("Upper") for c in cells):
                col = next(i for i, c in enumerate(cells) if c.startswith("Upper"))
                continue
            if col is None or not line.startswith("|") or len(cells) <= col:
                continue
            task = cells[0].split()[0].strip("*")
            m = re.search(r"\((\d+)\)", cells[col])
            if m and task in envs_mjx.list_tasks() and task not in out:
                out[task] = int(m.group(1))  # first row per task: the current version, not "v1"
    return out


def best_phases(args, tasks) -> tuple[dict[str, int], str]:
    if args.phase:
        return phases_from_arg(args.phase, tasks), "--phase"
    candidates = [args.sweep_json] if args.sweep_json else sorted(glob.glob(os.path.join(ROOT, "docs/results/**/*.json"), recursive=True))
    for path in candidates:
        found = phases_from_sweep_json(path)
        if set(tasks) <= set(found):
            return {t: found[t] for t in tasks}, os.path.relpath(path, ROOT)
    if args.sweep_json:
        raise SystemExit(f"{args.sweep_json} has no best_phase for every task of {tasks}")
    md = os.path.join(ROOT, "docs/PHASE_GAP.md")
    found = phases_from_phase_gap_md(md)
    missing = sorted(set(tasks) - set(found))
    if missing:
        raise SystemExit(f"no best phase for {missing} in docs/PHASE_GAP.md; pass --phase or --sweep-json")
    return {t: found[t] for t in tasks}, "docs/PHASE_GAP.md (Upper (phi) column)"


def make_recorder(env):
    """jit(vmap) of `(key, phase, horizon) -> ScheduleRecord`: the expert chunker of
    scripts/phase_sweep_expert.py (noisy observation, the instance's own mode, reset from
    `split(key)[0]`, so instance i is the sweep's instance i), recorded step by step."""
    import jax

    from envs_mjx.render import record_schedule

    def run(key, phase, horizon):
        k_reset, k_run = jax.random.split(key)
        state = env.reset(k_reset)

        def plan(s, k):
            return env.expert_chunk(s.obs, s.info["step"], k, CHUNK, mode=s.info["mode"])

        def horizon_fn(idx, k):
            del k
            return jax.numpy.where(idx == 0, phase, horizon)

        return record_schedule(env.step, plan, horizon_fn, state, k_run, CHUNK, env.episode_length)

    return jax.jit(jax.vmap(run))


def pick_instance(success_fixed: np.ndarray, success_phase: np.ndarray) -> tuple[int, str]:
    """First instance where the best phase succeeds and fixed-50 fails, else any disagreement,
    else 0."""
    for i in range(len(success_fixed)):
        if success_phase[i] and not success_fixed[i]:
            return i, "first instance where the best phase succeeds and fixed-50 fails"
    for i in range(len(success_fixed)):
        if success_phase[i] != success_fixed[i]:
            return i, "first instance where the two schedules differ in outcome"
    return 0, "no instance differs in outcome; instance 0"


def write_index_md(path: str, index: dict) -> None:
    """docs/media/README.md: every GIF of gallery.json with what it shows."""
    lines = [
        "# Gallery (generated by scripts/render_gallery.py; see gallery.json)",
        "",
        "The expert chunker (H = 50 actions planned from the noisy observation, open loop) on one",
        "instance per task: fixed-50 (left) and the best phase of docs/PHASE_GAP.md (right: the",
        "first chunk executes phi actions, every later one 50). The border turns orange and a tick",
        "marks the timeline at every replan; the last frame says whether the task succeeded.",
        "Playback at twice real time. Instances were selected (see `selection`), so the outcomes",
        "illustrate the effect; they are not success rates.",
        "",
    ]
    for task, r in index.items():
        outcome = ", ".join(f"{k} {'success' if v else 'failure'}" for k, v in r["success"].items())
        lines += [f"## {task}", "", f"![{task}]({task}.gif)", ""]
        lines += [f"{r['setting']} setting, seed {r['seed']}, instance {r['instance']} ({r['selection']}): {outcome}.", ""]
    with open(path, "w") as f:
        f.write("\n".join(lines))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(envs_mjx.list_tasks()), help="comma-separated task names")
    p.add_argument("--setting", default="clean", choices=sorted(envs_mjx.SETTINGS))
    p.add_argument("--phase", default="", help="best phase: one phi for every task or task=phi,... (default: see above)")
    p.add_argument("--sweep-json", default="", help="scripts/phase_sweep_expert.py --out file to read best phases from")
    p.add_argument("--seed", type=int, default=0, help="instance keys as scripts/phase_sweep_expert.py --seed")
    p.add_argument("--search", type=int, default=8, help="instances searched for one where the schedules differ (0: instance 0)")
    p.add_argument("--out", default=os.path.join(ROOT, "docs/media"), help="output directory")
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--frame-step", type=int, default=2, help="GIF shows every k-th control step")
    p.add_argument("--speed", type=float, default=2.0, help="GIF playback speed relative to real time")
    p.add_argument("--readme-task", default="hang_ring", help="task whose fixed-50 GIF is also written alone")
    p.add_argument("--mp4", action="store_true", help="also write full-rate MP4s")
    args = p.parse_args(argv)

    from bcp_jax.xla_cpu import avoid_cpu_lapack_deadlock, deadlock_possible

    searched = max(args.search, 1)  # instances searched per task
    # before the first computation; the recorder runs fixed-50 and the best phase on each searched instance
    avoid_cpu_lapack_deadlock(deadlock_possible(args.setting, 2 * searched))

    import jax

    from bcp_jax.video import write_episode_videos
    from envs_mjx.render import EpisodeTrace, select_gl_backend

    backend = select_gl_backend()
    tasks = [t for t in args.tasks.split(",") if t]
    phases, source = best_phases(args, tasks)
    print(f"GL backend {backend}; best phases from {source}: {phases}", flush=True)
    os.makedirs(args.out, exist_ok=True)
    index_path = os.path.join(args.out, "gallery.json")
    index = {}
    if os.path.exists(index_path):
        with open(index_path) as f:
            index = json.load(f).get("tasks", {})
    fps = 50.0  # ctrl_dt = 0.02
    gif_fps = fps * args.speed / args.frame_step
    for task in tasks:
        t0 = time.time()
        env = envs_mjx.make(task, args.setting)
        phi = phases[task]
        n = searched
        keys = np.asarray(jax.random.split(jax.random.PRNGKey(args.seed), n))  # phase sweep's instance keys
        K = np.concatenate([keys, keys])
        PH = np.array([CHUNK] * n + [phi] * n, np.int32)
        HZ = np.full(2 * n, CHUNK, np.int32)
        rec = jax.device_get(make_recorder(env)(K, PH, HZ))
        succ = np.asarray(rec.success) > 0
        i, why = pick_instance(succ[:n], succ[n:]) if args.search else (0, "instance 0 (--search 0)")
        labels = ["fixed-50", f"phase-{phi}"]
        traces = []
        for row, label in zip((i, n + i), labels):
            one = jax.tree.map(lambda x: x[row], rec)
            traces.append(EpisodeTrace.from_padded(task, label, **one.as_dict()))
        common = dict(
            width=args.width,
            height=args.height,
            fps=fps,
            gif_width=args.width,
            gif_height=args.height,
            gif_frame_step=args.frame_step,
            gif_fps=gif_fps,
            timeline_steps=env.episode_length,
            mp4=args.mp4,
        )
        made = write_episode_videos(args.out, env.mj_model, traces, stem=task, per_strategy=False, **common)
        side = made.pop("side_by_side.gif")
        os.replace(side, os.path.join(args.out, f"{task}.gif"))
        files = [f"{task}.gif"] + [os.path.basename(v) for v in made.values()]
        if task == args.readme_task:
            made = write_episode_videos(args.out, env.mj_model, traces[:1], stem=task, **{**common, "mp4": False})
            files += [os.path.basename(v) for v in made.values()]
        index[task] = {
            "files": files,
            "setting": args.setting,
            "seed": args.seed,
            "instance": i,
            "selection": why + (f" among instances 0..{n - 1}" if args.search else ""),
            "phase": phi,
            "phase_source": source,
            "success": {labels[0]: bool(succ[i]), labels[1]: bool(succ[n + i])},
            "searched_success_rate": {labels[0]: float(succ[:n].mean()), labels[1]: float(succ[n:].mean())},
            "planner_calls": {lab: int(t.replan.sum()) for lab, t in zip(labels, traces)},
            "steps": {lab: t.num_steps for lab, t in zip(labels, traces)},
        }
        print(f"[{task}] {time.time() - t0:.0f}s instance {i} ({why}); " + ", ".join(f"{k}: {'success' if v else 'failure'}" for k, v in index[task]["success"].items()), flush=True)
        with open(index_path + ".tmp", "w") as f:
            json.dump({"gl_backend": backend, "gif_fps": gif_fps, "frame_step": args.frame_step, "tasks": index}, f, indent=1)
        os.replace(index_path + ".tmp", index_path)
    write_index_md(os.path.join(args.out, "README.md"), index)
    total = sum(os.path.getsize(os.path.join(args.out, f)) for f in os.listdir(args.out))
    print(f"{args.out}: {total / 1e6:.2f} MB in all")


if __name__ == "__main__":
    main()
