"""The trained heads shipped in bcp_jax/assets/heads: every manifest verifies, a damaged or
mismatched head is refused in one line, and a shipped head behaves exactly as the run it came from.

The last part evaluates flow/hang_ring and act/hang_ring from their params.npz on the instances
whose per-instance outcomes (successes, calls, and the horizon sampled at every decision)
`scripts/ship_heads.py --references` recorded from the *run archive's* checkpoint, with the same
function, `bcp_jax.eval.outcomes.reference_outcomes`. One session-scoped fixture compiles the two
rollouts (about a minute each on 2 CPU cores; the episodes take seconds). The other tests compile
nothing.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from bcp_jax import head_assets
from bcp_jax.base.export import read_policy_manifest
from bcp_jax.checkpoint import LoadedHead
from bcp_jax.config import ConfigError
from bcp_jax.eval.outcomes import reference_outcomes
from bcp_jax.head_assets import ShippedHeadError, list_shipped_heads, load_head_dir, load_shipped_head
from bcp_jax.io import sha256_bytes, sha256_file, versions

HEADS = ("act/hang_ring", "act/press_buttons", "act/put_in_basket", "flow/hang_ring", "flow/peg_insert",
         "flow/place_pad", "flow/press_buttons", "flow/put_in_basket", "flow/stack_blocks")
# the heads whose manifests record reference outcomes (scripts/ship_heads.py REFERENCE_HEADS)
REFERENCE_HEADS = ("flow/hang_ring", "act/hang_ring")


def _one_line_error(call, *words) -> str:
    with pytest.raises(ShippedHeadError) as caught:
        call()
    message = str(caught.value)
    assert len(message.splitlines()) == 1, message
    for word in words:
        assert word in message, (word, message)
    return message


@pytest.fixture
def head_copy(tmp_path):
    """A writable copy of flow/hang_ring, to damage."""
    target = tmp_path / "hang_ring"
    shutil.copytree(head_assets.shipped_head_dir("flow/hang_ring"), target)
    return target


def _edit_manifest(directory, edit) -> None:
    path = directory / head_assets.MANIFEST_FILE
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))


# ----------------------------------------------------------------------------- every shipped head


def test_the_reported_heads_are_shipped():
    assert list_shipped_heads() == sorted(HEADS)


@pytest.mark.parametrize("name", HEADS)
def test_every_manifest_verifies(name):
    loaded = load_shipped_head(name)
    assert isinstance(loaded, LoadedHead)  # what checkpoint.load_head(run_dir) returns
    base, task = name.split("/")
    assert (loaded.config.base_policy, loaded.config.task) == (base, task)
    assert loaded.step == loaded.config.optim.train_steps == 300  # finished runs only
    manifest = loaded.manifest
    assert manifest["base"]["sha256"] == read_policy_manifest(base)["sha256"]
    assert len(manifest["training"]["commit"]) == 40 and manifest["training"]["seed"] == loaded.config.seed
    flat = head_assets.flatten_params(loaded.params)
    assert sum(v.size for v in flat.values()) == manifest["params"]["count"]
    # the file is in its canonical, byte-stable form: writing its parameters again gives its sha256
    assert sha256_bytes(head_assets.params_npz_bytes(flat)) == manifest["params"]["sha256"]


# ----------------------------------------------------------------------------- one-line refusals


def test_an_unknown_name_lists_the_shipped_heads():
    message = _one_line_error(lambda: load_shipped_head("flow/lift_cube"), "flow/lift_cube", *HEADS)
    assert message.startswith("unknown shipped head")
    assert issubclass(ShippedHeadError, ConfigError) and issubclass(ShippedHeadError, ValueError)


def test_a_flipped_byte_in_params_is_refused(head_copy):
    path = head_copy / head_assets.PARAMS_FILE
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01  # inside a weight: the file still loads, only its sha256 tells
    path.write_bytes(bytes(data))
    _one_line_error(lambda: load_head_dir(str(head_copy)), str(path), "sha256", "does not match")


def test_a_manifest_naming_another_base_is_refused(head_copy):
    other = read_policy_manifest("act")["sha256"]
    _edit_manifest(head_copy, lambda m: m["base"].update(sha256=other))
    _one_line_error(lambda: load_head_dir(str(head_copy)), "manifest.json", other,
                    read_policy_manifest("flow")["sha256"], "trained on base 'flow'")
    _edit_manifest(head_copy, lambda m: m["base"].update(name="pi0"))
    _one_line_error(lambda: load_head_dir(str(head_copy)), "manifest.json", "'pi0' is not a shipped base policy")


def test_params_that_do_not_fit_the_head_are_refused(head_copy):
    path = head_copy / head_assets.PARAMS_FILE
    flat = head_assets.read_params_npz(str(path))

    def ship(flat):  # a consistent file and sha256: only the shapes are wrong
        head_assets.write_params_npz(str(path), flat)
        _edit_manifest(head_copy, lambda m: m["params"].update(sha256=sha256_file(str(path))))

    ship({**flat, "params/logits/kernel": flat["params/logits/kernel"][:, :5]})
    _one_line_error(lambda: load_head_dir(str(head_copy)), str(path), "do not fit",
                    "params/logits/kernel has shape (256, 5), the head needs (256, 7)")
    ship({k: v for k, v in flat.items() if k != "params/layer_1/Dense_0/bias"})
    _one_line_error(lambda: load_head_dir(str(head_copy)), "params/layer_1/Dense_0/bias is missing")
    ship({**flat, "params/cls": flat["params/cls"].astype(np.float64)})
    _one_line_error(lambda: load_head_dir(str(head_copy)), "params/cls has dtype float64; allowed: float32")


def test_a_manifest_of_another_format_is_refused(head_copy):
    _edit_manifest(head_copy, lambda m: m.update(format="bcp_jax.head/0"))
    _one_line_error(lambda: load_head_dir(str(head_copy)), "format 'bcp_jax.head/0'", head_assets.FORMAT)


# ----------------------------------------------------------------------------- the same as the run


def _outcomes_of_shipped(name: str) -> tuple[dict, dict]:
    """(the manifest's reference, the outcomes of the shipped params.npz with its settings)."""
    loaded = load_shipped_head(name)
    reference = loaded.manifest["reference"]
    settings = {key: reference[key] for key in ("instances", "episode_length", "seed", "setting")}
    return reference, reference_outcomes(loaded, **settings)


@pytest.fixture(scope="session")
def shipped_outcomes():
    """Outcomes of each reference head: one rollout compile per head, nearly all of the time."""
    return {name: _outcomes_of_shipped(name) for name in REFERENCE_HEADS}


@pytest.mark.parametrize("name", REFERENCE_HEADS)
def test_a_shipped_head_reproduces_its_run_instance_by_instance(shipped_outcomes, name):
    reference, found = shipped_outcomes[name]
    assert reference["computed_from"] == "the run archive's checkpoint"
    assert reference["temperature"] == load_shipped_head(name).config.grpo.temperature and not reference["greedy"]
    for key in ("success", "calls", "executed_steps", "steps_chosen"):
        # the libraries are named: other jax/mujoco versions may compute other (equally valid) episodes
        assert found[key] == reference["outcomes"][key], (name, key, "recorded with", reference["versions"],
                                                          "running", versions())
