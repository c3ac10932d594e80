"""Typed configs: paper defaults, files plus overrides, errors that name the key."""

import dataclasses
from pathlib import Path

import pytest

from bcp_jax import BCPConfig, ConfigError, load_config, to_dict

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_defaults_are_the_paper_values():
    config = BCPConfig()
    assert config.grpo.group_size == 8 and config.grpo.temperature == 1.0
    assert (config.grpo.clip_low, config.grpo.clip_high, config.grpo.entropy_coef) == (0.2, 0.28, 0.05)
    assert (config.grpo.update_epochs, config.grpo.batch_decisions) == (2, 512)
    assert (config.reward.delta_plus, config.reward.delta_minus) == (0.7, 0.3)
    assert config.optim == dataclasses.replace(config.optim, learning_rate=1e-4, schedule="constant",
                                               weight_decay=0.001, grad_clip=1.0, train_steps=300)
    assert config.horizons.candidates == (15, 20, 25, 30, 35, 40, 45, 50)
    assert config.horizons.prediction_horizon == 50 and config.horizons.reference_steps == 50
    assert (config.head.kind, config.head.num_layers, config.head.num_heads) == ("bernoulli", 2, 8)


def test_default_file_equals_dataclass_defaults():
    assert load_config(BCPConfig, CONFIGS / "default.toml") == dataclasses.replace(BCPConfig())


BCP_CONFIG_FILES = sorted((CONFIGS / "ablations").glob("*.toml")) + [CONFIGS / "cpu.toml"]


@pytest.mark.parametrize("path", BCP_CONFIG_FILES, ids=lambda p: p.stem)
def test_every_shipped_config_loads_and_differs_from_default(path):
    config = load_config(BCPConfig, path)
    assert config != BCPConfig()


ABLATION_FILES = sorted((CONFIGS / "ablations").glob("*.toml"))

# Paper Table 5 (Hanging Mug ablation; runtime in Table 7): row -> (file, head.kind, reward.kind).
TABLE_5 = {
    "RL (Softmax Head)": (CONFIGS / "ablations" / "softmax_head.toml", "softmax", "success"),
    "RL (BC Head)": (CONFIGS / "ablations" / "success_reward.toml", "bernoulli", "success"),
    "RL (BC Head) + RER": (CONFIGS / "default.toml", "bernoulli", "rer"),
}


@pytest.mark.parametrize("path", ABLATION_FILES, ids=lambda p: p.stem)
def test_every_ablation_loads_and_names_its_table(path):
    config = load_config(BCPConfig, path)
    assert config.out_dir != BCPConfig().out_dir  # each ablation writes its own run directory
    assert path.read_text().startswith("# Paper Table"), f"{path.name}: first line must name its paper table"


def test_table_5_trio_is_three_configs_one_change_apart():
    configs = {row: load_config(BCPConfig, path) for row, (path, _, _) in TABLE_5.items()}
    for row, (path, head_kind, reward_kind) in TABLE_5.items():
        assert (configs[row].head.kind, configs[row].reward.kind) == (head_kind, reward_kind), (row, path.name)
    softmax, bernoulli, rer = configs.values()
    # each step of the table changes exactly one thing (plus the run directory)
    assert dataclasses.replace(softmax, head=bernoulli.head, out_dir=bernoulli.out_dir) == bernoulli
    assert dataclasses.replace(bernoulli, reward=rer.reward, out_dir=rer.out_dir) == rer


def test_overrides_are_typed():
    config = load_config(
        BCPConfig,
        CONFIGS / "default.toml",
        ["grpo.temperature=1.6", "head.kind=softmax", "horizons.candidates=[20, 30, 40, 50]", "optim.learning_rate=3e-4", "seed=7"],
    )
    assert config.grpo.temperature == 1.6 and isinstance(config.grpo.temperature, float)
    assert config.head.kind == "softmax"
    assert config.horizons.candidates == (20, 30, 40, 50)
    assert config.optim.learning_rate == 3e-4 and config.seed == 7
    assert to_dict(config)["horizons"]["candidates"] == [20, 30, 40, 50]


@pytest.mark.parametrize(
    "override, message",
    [
        ("grpo.tempreature=1.6", r"unknown config key grpo\.tempreature.*grpo\.temperature"),
        ("nonsense=1", "unknown config key nonsense"),
        ("head.kind=ordinal", r"head\.kind='ordinal' is not allowed; allowed: 'bernoulli', 'softmax'"),
        ("horizons.candidates=[50, 40]", r"horizons\.candidates=\[50, 40\].*strictly increasing"),
        ("horizons.candidates=[15, 60]", r"horizons\.candidates.*outside \[1, 50\]"),
        ("grpo.group_size=1", r"grpo\.group_size=1 must be >= 2"),
        ("grpo.group_size=2.5", r"grpo\.group_size=2\.5 must be an integer"),
        ("grpo.clip_high=0.1", r"grpo\.clip_high=0\.1 must be >= grpo\.clip_low=0\.2"),
        ("grpo.temperature=0", r"grpo\.temperature=0\.0 must be > 0"),
        ("optim.schedule=linear", r"optim\.schedule='linear' is not allowed"),
        ("setting=noisy", r"setting='noisy' is not allowed; allowed: 'clean', 'randomized'"),
        ("head.width=30", r"head\.width=30 must be divisible by head\.num_heads=8"),
        ("grpo=3", r"grpo must be a table"),
        ("seed.value=3", r"seed is a value, not a section"),
        ("temperature", r"must look like section\.key=value"),
    ],
)
def test_bad_values_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(BCPConfig, None, [override])


def test_bad_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[grpo]\ngroup_sise = 8\n")
    with pytest.raises(ConfigError, match=r"unknown config key grpo\.group_sise"):
        load_config(BCPConfig, bad)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(BCPConfig, tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[grpo\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(BCPConfig, broken)


def test_base_configs_load_and_base_toml_is_the_defaults():
    from bcp_jax.base.config import BaseTrainConfig, load_base_config

    assert load_base_config(str(CONFIGS / "base.toml")) == BaseTrainConfig()
    shipped = load_base_config(str(CONFIGS / "base_shipped.toml"))
    assert shipped.model.width == 128 and shipped.demos.expert_reads == "noisy"
    with pytest.raises(ConfigError, match="model.kind"):
        load_base_config(str(CONFIGS / "base.toml"), ["model.kind=diffusion"])


# ----------------------------------------------------------------------------- non-finite values, suggestions


FLOAT_KEYS = ["head.init_std", "reward.delta_plus", "reward.delta_minus", "grpo.temperature", "grpo.clip_low",
              "grpo.clip_high", "grpo.entropy_coef", "optim.learning_rate", "optim.weight_decay", "optim.grad_clip"]


@pytest.mark.parametrize("key", FLOAT_KEYS)
@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_every_float_setting_refuses_non_finite_values(key, value):
    with pytest.raises(ConfigError, match=f"{key}=.* must be a finite number"):
        load_config(BCPConfig, None, [f"{key}={value}"])


def test_check_finite_range_is_one_helper_for_everyone():
    from bcp_jax.config import check_finite_range, check_finite_range

    assert check_finite_range is check_finite_range
    check_finite_range("x", 3, low=0, high=3)
    for bad in (float("nan"), float("inf"), -1, 4, True, "3"):
        with pytest.raises(ConfigError, match="x="):
            check_finite_range("x", bad, low=0, high=3)
    with pytest.raises(ConfigError, match="x=0 must be > 0"):
        check_finite_range("x", 0, low=0, low_open=True)


@pytest.mark.parametrize("wrong, meant", [("train_steps", "optim.train_steps"), ("temperature", "grpo.temperature"),
                                          ("optim.learnig_rate", "optim.learning_rate"), ("hed.width", "head.width"),
                                          ("grpo.train_steps", "optim.train_steps")])
def test_an_unknown_key_names_the_closest_known_one(wrong, meant):
    with pytest.raises(ConfigError, match=rf"unknown config key {wrong} \(did you mean {meant}\?\)"):
        load_config(BCPConfig, None, [f"{wrong}=1"])


def test_an_unknown_key_in_a_file_is_suggested_too(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[optim]\ntrain_step = 3\n")
    with pytest.raises(ConfigError, match=r"unknown config key optim.train_step \(did you mean optim.train_steps\?\)"):
        load_config(BCPConfig, path)


@pytest.mark.parametrize("key", ["out_dir", "base_policy"])
def test_empty_paths_are_refused(key):
    with pytest.raises(ConfigError, match=f"{key}='' must not be empty"):
        load_config(BCPConfig, None, [f'{key}=""'])


def test_default_configs_load_from_any_directory(tmp_path, monkeypatch):
    # bcp-train / bcp-eval name configs/*.toml; outside a checkout they come from the installed package
    from bcp_jax.config import BCPConfig, load_config, resolve_config_path

    monkeypatch.chdir(tmp_path)
    assert resolve_config_path("configs/cpu.toml").is_file()
    assert load_config(BCPConfig, "configs/default.toml").task == "hang_ring"
    with pytest.raises(ConfigError, match="config file configs/missing.toml does not exist"):
        load_config(BCPConfig, "configs/missing.toml")
