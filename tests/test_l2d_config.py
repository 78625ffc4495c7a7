"""L2DConfig checks itself: a bad value is a ConfigError naming the field and the rule, whoever builds the config."""

from __future__ import annotations

import dataclasses
import json
import typing

import numpy as np
import pytest

from worker.l2d.config import LIMITS, ConfigError, L2DConfig, check_field, limits_json


def test_the_default_config_and_its_json_round_trip_are_valid():
    config = L2DConfig()
    assert L2DConfig.from_json(config.to_json()) == config
    assert L2DConfig.from_json(json.loads(json.dumps(config.to_json()))) == config  # lists back to tuples


@pytest.mark.parametrize(("changes", "field", "message"), [
    ({"batch_size": 0}, "batch_size", "batch_size: must be at least 1, got 0"),
    ({"seed": -1}, "seed", "seed: must not be negative, got -1"),
    ({"seed": 2**32}, "seed", "seed: must be at most 4294967295"),
    ({"critic_steps": "many"}, "critic_steps", "critic_steps: expected an integer, got 'many'"),
    ({"critic_steps": 10.0}, "critic_steps", "critic_steps: expected an integer, got 10.0"),
    ({"use_actions": 1}, "use_actions", "use_actions: expected true or false, got 1"),
    ({"learning_rate": 0.0}, "learning_rate", "learning_rate: must be greater than 0"),
    ({"time_warp": float("nan")}, "time_warp", "time_warp: must be a finite number"),
    ({"propagation": 1.0}, "propagation", "propagation: must be between 0 and 0.999"),
    ({"scoring": "best"}, "scoring", "scoring: must be one of 'mean_critic', 'fraction_good', 'rank_gmm'"),
    ({"device": "gpu"}, "device", "device: must be one of 'auto', 'cpu', 'cuda', got 'gpu'"),
    ({"tremor_scale": (2.0, 1.0)}, "tremor_scale", "tremor_scale: must be two numbers, low and high, with 0 < low"),
    ({"style_speed": [1.0]}, "style_speed", "style_speed: expected a list of two numbers"),
    ({"obs_keys": ()}, "obs_keys", "obs_keys: must name at least one observation key"),
    ({"ignored_cues": ["speed"]}, "ignored_cues", "ignored_cues: each at most once, of 'length', "),
    ({"ignored_cues": ["sparc", "sparc"]}, "ignored_cues", "ignored_cues: each at most once"),
    ({"segment_length": 1}, "segment_length", "segment_length: must be at least 2"),  # SegmentBank's own rule
])
def test_a_bad_value_is_a_config_error_naming_the_field_and_the_rule(changes, field, message):
    with pytest.raises(ConfigError, match="^" + message.replace("(", r"\(").replace(")", r"\)")) as raised:
        L2DConfig(**changes)
    assert raised.value.field == field and isinstance(raised.value, ValueError)
    with pytest.raises(ConfigError):
        L2DConfig().replace(**changes)  # replace checks as construction does


def test_tremor_pairs_need_their_key_among_the_obs_keys():
    with pytest.raises(ConfigError, match=r"tremor_key 'robot0_eef_pos' must be one of obs_keys \(object\) while "
                                          "tremor_pairs is above 0") as raised:
        L2DConfig(obs_keys=("object",), tremor_pairs=0.5)
    assert raised.value.field == "tremor_key"
    assert L2DConfig(obs_keys=("object",)).tremor_pairs == 0.0  # off by default: any obs keys do
    assert L2DConfig(obs_keys=("object",), tremor_key="object", tremor_pairs=0.5).tremor_key == "object"


def test_hidden_size_must_split_over_the_attention_heads():
    with pytest.raises(ConfigError, match=r"hidden_size \(10\) must be a multiple of attention_heads \(3\)") as raised:
        L2DConfig(hidden_size=10, attention_heads=3)
    assert raised.value.field == "hidden_size"


def test_values_are_held_as_the_fields_types():
    config = L2DConfig(learning_rate=1, obs_keys=["object", "robot0_eef_pos"], seed=np.int64(3), cpu_threads=None)
    assert type(config.learning_rate) is float and config.obs_keys == ("object", "robot0_eef_pos")
    assert type(config.seed) is int and config.cpu_threads is None
    assert check_field("tremor_scale", [1, 2]) == (1.0, 2.0)


def test_every_bound_is_data_others_read():
    hints = typing.get_type_hints(L2DConfig)
    assert set(LIMITS) <= set(hints)
    served = limits_json()
    assert set(served) == {f.name for f in dataclasses.fields(L2DConfig)}
    assert served["critic_steps"] == {"type": "integer", "minimum": 1, "maximum": 100_000_000}
    assert served["cpu_threads"] == {"type": "integer", "nullable": True, "minimum": 1, "maximum": 1024}
    assert served["device"] == {"type": "string", "choices": ["auto", "cpu", "cuda"]}
    assert served["tremor_scale"]["exclusive_minimum"] == 0.0 and served["tremor_scale"]["ordered"]
    assert served["ignored_cues"]["min_items"] == 0 and "relifts" in served["ignored_cues"]["choices"]
    assert served["obs_keys"]["min_items"] == 1
    json.dumps(served)  # JSON as it is
    for name, default in L2DConfig().to_json().items():  # the defaults keep the limits
        check_field(name, default)


def test_a_saved_config_loads_as_it_was_trained_and_replace_checks_what_it_changes():
    # A model trained before a rule existed, or with a value a later rule refuses (`discern fit --steps` had no
    # upper bound; a model from before the tremor pairs may learn from keys without the tremor key).
    saved = {**L2DConfig().to_json(), "critic_steps": 200_000_000, "obs_keys": ["object"]}
    config = L2DConfig.from_saved(saved)
    assert config.critic_steps == 200_000_000 and config.obs_keys == ("object",)
    moved = config.replace(device="cpu", neighbours=3)
    assert moved.device == "cpu" and moved.critic_steps == 200_000_000
    with pytest.raises(ConfigError, match="device: must be one of"):
        config.replace(device="gpu")
    with pytest.raises(ConfigError, match="neighbours: must be at least 1"):
        config.replace(neighbours=0)
    assert L2DConfig.from_saved(L2DConfig().to_json()) == L2DConfig()  # equal by their fields


def test_a_model_saved_with_a_value_refused_today_still_loads(tmp_path):
    from worker.l2d.data import Demo
    from worker.l2d.pipeline import L2D

    rng = np.random.default_rng(0)
    demos = [Demo(f"demo_{i}", {"x": rng.normal(size=(30, 2)) * (1 + (i % 2))}, np.zeros((30, 2)),
                  "good" if i % 2 else "bad") for i in range(6)]
    model = L2D(L2DConfig(obs_keys=("x",), tremor_key="x", contrastive_steps=2, critic_steps=2, num_segments=50,
                          segment_length=8, device="cpu", ensemble_size=1)).fit(demos)
    model.save(tmp_path)
    meta = json.loads((tmp_path / "model.json").read_text())
    meta["config"]["critic_steps"] = 200_000_000  # past today's bound
    for key in ("tremor_pairs", "tremor_key"):  # saved before the tremor pairs: the default key is not learned
        del meta["config"][key]
    (tmp_path / "model.json").write_text(json.dumps(meta))
    loaded = L2D.load(tmp_path, device="cpu")
    assert loaded.config.critic_steps == 200_000_000 and loaded.config.tremor_pairs == 0.0
    assert [s.score for s in loaded.score(demos)] == [s.score for s in model.score(demos)]
    del meta["config"]["cue_view"], meta["config"]["cue_significance"]  # saved before the cue views and the check
    (tmp_path / "model.json").write_text(json.dumps(meta))
    older = L2D.load(tmp_path, device="cpu").config
    assert (older.cue_view, older.cue_significance) == ("level", 1.0)  # the cues as it read them
