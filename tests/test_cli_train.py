"""`train.py` end to end: a tiny real run on MJX with the shipped flow base, and the one-line
errors a user meets first (bad key, missing base policy, damaged archive)."""

import importlib.util
import json
from pathlib import Path

import train


def _eval_cli():
    spec = importlib.util.spec_from_file_location("eval_cli_train", Path(__file__).resolve().parents[1] / "eval.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _tiny(tmp_path, *extra):
    return ["task=place_pad", "episode_length=40", "grpo.instances_per_step=1", "grpo.group_size=2",
            "grpo.rollout_epochs=1", "grpo.batch_decisions=16", "head.width=16", "head.num_heads=2",
            "head.num_layers=1", "optim.train_steps=2", "checkpoint_every=1", f"out_dir={json.dumps(str(tmp_path / 'run'))}",
            *extra]


def test_train_main_runs_resumes_and_archives(tmp_path, capsys):
    archive = tmp_path / "run.tar.gz"
    assert train.main(["--config", "configs/cpu.toml", "--archive", str(archive), *_tiny(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "finished at step 2 of 2" in out
    rows = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(r)["step"] for r in rows] == [1, 2]
    assert (tmp_path / "run" / "training.png").stat().st_size > 0 and archive.stat().st_size > 0
    # resume from the archive into a new directory and go one step further
    more = _tiny(tmp_path, "optim.train_steps=3", f"out_dir={json.dumps(str(tmp_path / 'again'))}")
    assert train.main(["--config", "configs/cpu.toml", "--resume-from", str(archive), *more]) == 0
    rows = (tmp_path / "again" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(r)["step"] for r in rows] == [1, 2, 3]
    capsys.readouterr()
    # another config into the same run: one line naming the key and both values; nothing changed
    manifest = (tmp_path / "again" / "bcp_manifest.json").read_bytes()
    other = _tiny(tmp_path, "optim.train_steps=4", "grpo.temperature=1.6", f"out_dir={json.dumps(str(tmp_path / 'again'))}")
    assert train.main(["--config", "configs/cpu.toml", *other]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "grpo.temperature=1.0" in err and "grpo.temperature=1.6" in err, err
    assert "--fresh" in err and (tmp_path / "again" / "bcp_manifest.json").read_bytes() == manifest

    # eval.py on the trained head: the run's own base, the paired test, the head's size
    eval_cli = _eval_cli()
    run = str(tmp_path / "again")
    assert eval_cli.main(["compare", "--bcp-run", run, "--base", "act", "--tasks", "place_pad"]) == 2
    assert "was trained on base_policy='flow'" in capsys.readouterr().err
    out = tmp_path / "eval"
    assert eval_cli.main(["compare", "--bcp-run", run, "--tasks", "place_pad", "--episode-length", "40",
                          "--strategies", "fixed-50,bcp", "--episodes", "2", "--batch-size", "2", "--seed", "1000",
                          "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["base"] == "flow" and results["bcp_run_config"]["head"]["width"] == 16
    task = results["tasks"]["place_pad"]
    bcp = task["rows"][1]
    assert bcp["strategy"] == "bcp (step 3)" and bcp["trained_step"] == 3 and bcp["trainable_params"] > 0
    assert sum(map(sum, bcp["horizons_by_time"]["counts"])) == round(2 * bcp["calls"])
    (paired,) = task["paired"]
    assert (paired["a"], paired["b"], paired["n"]) == ("bcp (step 3)", "fixed-50", 2)

    # --fresh: the old run moves to previous_runs/<UTC time>/, a new one starts at step 0
    assert train.main(["--config", "configs/cpu.toml", "--fresh", *_tiny(tmp_path, "optim.train_steps=1")]) == 0
    (previous,) = (tmp_path / "run" / "previous_runs").iterdir()
    assert len((previous / "metrics.jsonl").read_text().splitlines()) == 2
    assert len((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()) == 1


def test_without_an_accelerator_the_cpu_config_is_announced_first(capsys):
    assert train.main(["optim.train_steps=0"]) == 2  # refused by validation right after the announcement
    captured = capsys.readouterr()
    assert captured.out.splitlines()[0].startswith("train.py: no accelerator found, so this runs configs/cpu.toml")
    assert "--config configs/default.toml" in captured.out
    assert "optim.train_steps=0 must be >= 1" in captured.err


def test_one_line_errors(tmp_path, capsys):
    assert train.main(["--config", "configs/cpu.toml", "base_policy=/no/such/policy", *_tiny(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "/no/such/policy" in err and len(err.splitlines()) == 1
    bad = tmp_path / "bad.tar.gz"
    bad.write_bytes(b"not an archive")
    assert train.main(["--config", "configs/cpu.toml", "--resume-from", str(bad), *_tiny(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(bad) in err and len(err.splitlines()) == 1
    assert train.main(["--config", "configs/cpu.toml", "grpo.no_such_key=1"]) == 2
    assert "unknown config key grpo.no_such_key" in capsys.readouterr().err


def test_show_config_lists_every_key_with_its_doc(capsys):
    assert train.main(["--show-config"]) == 0
    out = capsys.readouterr().out
    for key in ("grpo.rollout_epochs: int = 4", "optim.schedule: str = 'constant'", "seeds: int = 1"):
        assert key in out
    assert "micro_batch" not in out
