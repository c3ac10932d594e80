"""eval.py end to end: `eval.main([...])` on place_pad with the shipped flow base, 40-step
episodes and 1-2 instances, into a temporary directory.

Two real runs, four MJX rollout compiles in all (about 25-60 s each on 2 CPU cores): compare of
fixed-50 and random with `--render 1` (two evaluations, two traced video batches) and a sweep of
two phases; the config, CLI-parsing and paired-test checks compile nothing.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from bcp_jax.cli import evaluate as cli
from bcp_jax.config import ConfigError, load_config
from bcp_jax.eval.compare import horizons_by_time
from bcp_jax.eval.config import EvalConfig, shell_overrides
from bcp_jax.eval.report import paired_tests

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("eval_cli", ROOT / "eval.py")
eval_cli = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(eval_cli)

TINY = ["--tasks", "place_pad", "--episode-length", "40"]


def _read(out: Path) -> dict:
    return json.loads((out / "results.json").read_text())


# ----------------------------------------------------------------------------- config and parsing


def test_bad_config_key_or_value_is_one_line_and_exit_2(tmp_path, capsys):
    cases = {
        ("compare", "nonsense=1"): ["unknown config key nonsense", "allowed keys here"],
        ("compare", "--episodes", "0"): ["episodes=0 must be >= 1"],
        ("compare", "--strategies", "fixed-50,fixed-99"): ["strategies[1]='fixed-99'", "1..50"],
        ("compare", "--strategies", "bcp"): ["needs head"],
        ("compare", "--aac-alpha", "nan"): ["baselines.aac_alpha=nan must be a finite number"],
        ("compare", "--trigger-threshold", "inf"): ["baselines.trigger_threshold=inf must be a finite number"],
        ("compare", "baselines.uncertainty_threshold=-inf"): ["must be a finite number"],
        ("compare", "--aac-samples", "100000"): ["baselines.aac_samples=100000 must be <= 256"],
        ("compare", "--seed", "-1"): ["seed=-1 must be >= 0"],
        ("compare", "--episode-length", "601"): ["episode_length=601 must be <= 600"],
        ("compare", "--episodes", "1.5"): ["episodes"],
        ("compare", "--head", "a", "--bcp-run", "b"): ["name two heads"],
        ("compare", "--head", "no/such_head", "--strategies", "bcp"): ["head='no/such_head' is neither a run "
                                                                       "directory nor a shipped head; shipped heads:"],
        ("sweep", "sweep.horizon=60"): ["sweep.horizon=60 must be <= 50"],
        ("compare", "--tasks", "nope"): ["tasks[0]='nope' is not allowed", "place_pad"],
        ("compare", "--config", str(tmp_path / "missing.toml")): ["missing.toml does not exist"],
    }
    for argv, words in cases.items():
        assert eval_cli.main([*argv, "--out", str(tmp_path / "never")]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("eval.py: config error: "), err
        for word in words:
            assert word in err, (argv, err)
    assert not (tmp_path / "never").exists()  # stopped before anything ran


def test_an_unknown_head_lists_the_shipped_ones(tmp_path, capsys):
    from bcp_jax.head_assets import list_shipped_heads

    assert eval_cli.main(["compare", "--head", "flow/nope", "--tasks", "place_pad", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "shipped heads: " in err, err
    assert list_shipped_heads()  # the heads ship with the package
    for name in list_shipped_heads():
        assert name in err


def test_show_config_lists_every_key(capsys):
    assert eval_cli.main(["--show-config"]) == 0
    text = capsys.readouterr().out
    for key in ("tasks", "head", "strategies", "episode_length", "baselines.aac_alpha", "sweep.horizon", "sweep.phase_step",
                "render.episodes", "render.gif_width"):
        assert f"  {key}: " in text, key


def test_sub_commands_and_the_former_flags():
    assert cli.parse_command(["--tasks", "place_pad"])[0] == "compare"  # no sub-command: compare
    command, args = cli.parse_command(["--tasks", "place_pad", "--phase-sweep", "--sweep-horizon", "30"])
    assert command == "sweep" and cli.config_from_args(args).sweep.horizon == 30
    _, args = cli.parse_command(["compare", "--greedy", "--aac-alpha", "2", "--render", "1",
                                      "--strategies", "fixed-30,aac", "--candidates", "20,30"])
    cfg = cli.config_from_args(args)
    assert cfg.greedy and cfg.baselines.aac_alpha == 2.0 and cfg.render.episodes == 1
    assert cfg.strategies == ("fixed-30", "aac") and cfg.candidates == (20, 30)


def test_config_file_then_flags_then_overrides(tmp_path):
    path = tmp_path / "eval.toml"
    path.write_text('tasks = ["place_pad", "hang_ring"]\nepisodes = 7\nseed = 1\n[sweep]\nhorizon = 25\n')
    _, args = cli.parse_command(["sweep", "--config", str(path), "--episodes", "3", "seed=4"])
    cfg = cli.config_from_args(args)
    assert (cfg.tasks, cfg.episodes, cfg.seed, cfg.sweep.horizon) == (("place_pad", "hang_ring"), 3, 4, 25)
    assert cfg.sweep.phases()[-1] == 25


def test_shell_overrides_take_comma_lists_and_any_text():
    got = shell_overrides(EvalConfig, ["tasks=place_pad,hang_ring", "candidates=20,30", "base=1", "out=runs/x",
                                       "episodes=3", "candidates=[25, 50]"])
    cfg = load_config(EvalConfig, None, got)
    assert cfg.tasks == ("place_pad", "hang_ring") and cfg.base == "1" and cfg.out == "runs/x"
    assert cfg.episodes == 3 and cfg.candidates == (25, 50)
    with pytest.raises(ConfigError, match=r"candidates\[1\]='x' must be an integer"):
        load_config(EvalConfig, None, shell_overrides(EvalConfig, ["candidates=20,x"]))


def test_paired_test_of_bcp_against_fixed_50():
    from bcp_jax.stats import mcnemar

    fixed = np.array([1, 0, 0, 1, 0, 0, 1, 0], np.float32)
    bcp = np.array([1, 1, 1, 0, 1, 1, 1, 0], np.float32)
    rows = [{"strategy": "fixed-50", "kind": "fixed"}, {"strategy": "random", "kind": "random"},
            {"strategy": "aac", "kind": "aac", "not_applicable": True}, {"strategy": "bcp (step 3)", "kind": "bcp"}]
    successes = {"fixed-50": fixed, "random": fixed, "bcp (step 3)": bcp}
    (paired,) = paired_tests(rows, successes)
    assert (paired["a"], paired["b"], paired["n"]) == ("bcp (step 3)", "fixed-50", 8)
    assert (paired["only_a"], paired["only_b"]) == (4, 1)  # bcp alone on 1, 2, 4, 5; fixed-50 alone on 3
    assert paired["p_value"] == pytest.approx(mcnemar(bcp, fixed)["p_value"])
    assert paired["difference"] == pytest.approx(0.375)
    assert paired_tests(rows[1:], successes) == []  # no fixed-50 row: no test


def test_horizons_by_time_bins_decisions_by_start_step():
    # two episodes: 50 | 15, 20, 15 (decisions at t = 0 | 0, 15, 35); zeros are decisions not made
    steps = np.array([[50, 0, 0], [15, 20, 15]])
    h = horizons_by_time(steps, episode_length=50)
    assert h["time_edges"] == [0, 25, 50] and len(h["counts"]) == 2
    # t in [0, 25): 50 (horizon bin 41-50), 15 and 20 (bin 11-20); t in [25, 50): 15 (bin 11-20)
    assert h["counts"][0] == [0, 2, 0, 0, 1] and h["counts"][1] == [0, 1, 0, 0, 0]
    assert h["mean_horizon"] == [pytest.approx(85 / 3), 15.0]
    assert horizons_by_time(np.zeros((1, 2), int), 50)["mean_horizon"] == [None, None]


# ----------------------------------------------------------------------------- end to end


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # ffmpeg is started with fork + exec
def test_compare_writes_rows_table_and_videos(tmp_path, monkeypatch):
    # one run for the rows and the videos: a separate `--render 1` run would compile the
    # fixed-50 evaluation once more (about a minute on 2 busy cores)
    import bcp_jax.io as demos

    saved = []  # every results.json written, in order: one per finished strategy, then the final one
    write_json = demos.atomic_write_json

    def recording_write_json(path, obj):
        if path.endswith("results.json"):
            saved.append(json.loads(json.dumps(obj)))
        write_json(path, obj)

    monkeypatch.setattr(demos, "atomic_write_json", recording_write_json)
    out = tmp_path / "compare"
    argv = ["compare", *TINY, "--strategies", "fixed-50,random", "--episodes", "2", "--batch-size", "2",
            "--render", "1", "--out", str(out), "render.width=160", "render.height=120"]
    assert eval_cli.main(argv) == 0
    results = _read(out)
    # a stopped evaluation keeps what it finished: results.json after each strategy, marked unfinished
    assert [(r["complete"], [row["strategy"] for row in r["tasks"]["place_pad"]["rows"]]) for r in saved] == [
        (False, ["fixed-50"]), (False, ["fixed-50", "random"]), (True, ["fixed-50", "random"])]
    assert results == saved[-1]
    assert results["command"] == "compare" and results["base"] == "flow"
    made = results["provenance"]  # where the numbers came from, as data
    assert made["device"] == "cpu" and made["commit"] and made["date"].endswith("Z")
    assert set(made["versions"]) >= {"jax", "mujoco", "flax"}
    assert results["config"]["episode_length"] == 40 and results["config"]["strategies"] == ["fixed-50", "random"]
    task = results["tasks"]["place_pad"]
    assert task["episode_length"] == 40 and task["paired"] == []  # no bcp row: no paired test
    assert task["critical_stages"] == [[60, 72], [165, 177]]  # place_pad's grasp and release (ENVS.md)
    rows = {r["strategy"]: r for r in task["rows"]}
    assert list(rows) == ["fixed-50", "random"]
    for r in rows.values():
        assert 0.0 <= r["ci_lo"] <= r["success_rate"] <= r["ci_hi"] <= 1.0
        # place_pad's expert needs ~190 steps: every episode runs to the 40-step limit, in at most
        # ceil(40 / 15) = 3 chunks
        assert 1.0 <= r["calls"] <= 3.0 and r["executed_steps"] == 40.0
        assert r["runtime_paper_s"] > r["runtime_s"] > 0.0
    # 40 steps < one chunk of 50: fixed-50 calls the base once
    assert rows["fixed-50"]["calls"] == 1.0 and rows["fixed-50"]["mean_horizon"] == 50.0
    assert rows["random"]["mean_horizon"] <= 50.0
    for r in rows.values():  # per-instance successes and the horizons-by-time histogram
        assert len(r["successes"]) == 2 and np.mean(r["successes"]) == pytest.approx(r["success_rate"])
        assert np.sum(r["horizons_by_time"]["counts"]) == pytest.approx(2 * r["calls"])
    assert rows["fixed-50"]["horizons_by_time"]["mean_horizon"][0] == 50.0  # one decision at t = 0
    table = (out / "table.md").read_text().splitlines()
    assert table[0].startswith("| task | strategy | SR [95% CI]")
    assert [line.split(" | ")[1] for line in table[2:4]] == ["fixed-50", "random"]
    assert (out / "sr_vs_runtime.png").stat().st_size > 0

    (video,) = task["videos"]  # --render 1: the first instance under both strategies
    assert video["instance"] == 0 and video["replans"]["fixed-50"] == 1  # one chunk covers 40 steps
    assert video["replans"]["random"] >= 1
    stems = ["fixed-50", "random", "side_by_side"]
    assert video["files"] == sorted(f"videos/place_pad_ep0_{s}.{ext}" for s in stems for ext in ("gif", "mp4"))
    for name in video["files"]:
        assert (out / name).stat().st_size > 1000, name


def test_sweep_of_two_phases(tmp_path):
    out = tmp_path / "sweep"
    argv = ["sweep", *TINY, "--sweep-horizon", "20", "--phase-step", "10", "--episodes", "2", "--batch-size", "4",
            "--out", str(out)]
    assert eval_cli.main(argv) == 0
    task = _read(out)["tasks"]["place_pad"]
    assert task["phases"] == [10, 20] and len(task["success_by_phase"]) == 2
    assert task["original"] == task["success_by_phase"][-1]  # phi = E
    assert task["best_phase"] in (10, 20) and task["upper"] >= task["lower"]
    table = (out / "table.md").read_text().splitlines()
    assert table[0].startswith("| task | Original (phi=E) |") and table[2].startswith("| place_pad |")
    assert (out / "phase_sweep.png").stat().st_size > 0


def test_compare_of_a_shipped_head_on_its_own_base(tmp_path):
    name = "flow/place_pad"  # a head on its own task; the heads ship with the package
    out = tmp_path / "shipped"
    argv = ["compare", "--head", name, "--tasks", "place_pad", "--episode-length", "40", "--strategies", "bcp",
            "--episodes", "1", "--batch-size", "1", "--out", str(out)]
    assert eval_cli.main(argv) == 0
    results = _read(out)
    assert results["base"] == name.split("/")[0] and results["config"]["head"] == name  # the head's own base
    (row,) = results["tasks"]["place_pad"]["rows"]
    assert row["kind"] == "bcp" and row["trainable_params"] > 0
    assert eval_cli.main([*argv[:-2], "--base", "act", "--out", str(tmp_path / "never")]) == 2  # not its base
