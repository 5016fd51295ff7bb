"""Experiment files: validation messages, overrides, round trips, presets."""

import filecmp
from pathlib import Path

import pytest

from forcerl_cli.config import ExperimentConfig, explain, load_experiment, preset_path
from forcerl_cli.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def problems_of(raw, overrides=()):
    with pytest.raises(ConfigError) as info:
        load_experiment(raw, overrides)
    return info.value.problems


def test_defaults_are_table_3_1_and_ch5_wall():
    cfg = ExperimentConfig()
    assert (cfg.arm.m1, cfg.arm.l1, cfg.arm.lc2, cfg.arm.J1) == (17.9, 0.40, 0.09, 0.167)
    assert (cfg.wall.x1, cfg.wall.gap_half, cfg.wall.x2) == (0.60, 0.10, 0.65)
    assert cfg.simulation.substeps_per_step == 100
    assert cfg.table_shape == (25, 25, 37)


def test_round_trip():
    cfg = load_experiment(ROOT / "experiments/recommended.yaml")
    assert ExperimentConfig.from_mapping(cfg.to_mapping()) == cfg


@pytest.mark.parametrize("name", ["thesis", "thesis-appendix", "recommended", "panda",
                                  "panda-surface"])
def test_presets_load_and_match_package_copies(name):
    path = ROOT / "experiments" / f"{name}.yaml"
    load_experiment(path)
    assert filecmp.cmp(path, preset_path(name), shallow=False)


def test_recommended_is_default():
    cfg = load_experiment(None)
    assert cfg.name == "recommended" and cfg.wall.side_walls and cfg.episodes.count == 10_000


def test_overrides_are_typed():
    cfg = load_experiment({}, ["learning.alpha=0.2", "seed=3", "wall.stiffness=1e5",
                               "wall.side_walls=true", "learning.terminal=absorb"])
    assert cfg.learning.alpha == 0.2 and cfg.seed == 3 and cfg.wall.stiffness == 1e5
    assert cfg.wall.side_walls is True and cfg.learning.terminal == "absorb"


def test_unknown_key_suggests_nearest():
    (msg,) = problems_of({"learning": {"aplha": 0.1}})
    assert "learning.aplha" in msg and "did you mean 'alpha'" in msg
    (msg,) = problems_of({"lerning": {}})
    assert "did you mean 'learning'" in msg
    (msg,) = problems_of({}, ["wall.stifness=3"])
    assert "did you mean 'stiffness'" in msg


def test_wrong_type():
    (msg,) = problems_of({"learning": {"alpha": "fast"}})
    assert msg.endswith("learning.alpha = 'fast': must be a number")
    (msg,) = problems_of({"episodes": {"count": 2.5}})
    assert "episodes.count = 2.5: must be an integer" in msg
    (msg,) = problems_of({"wall": {"side_walls": 1}})
    assert "must be true or false" in msg


@pytest.mark.parametrize("section,key,value,allowed", [
    ("learning", "alpha", 0.0, "(0, 1]"),
    ("learning", "alpha", 1.5, "(0, 1]"),
    ("learning", "gamma", 1.0, "[0, 1)"),
    ("learning", "epsilon", -0.1, "[0, 1]"),
    ("learning", "n_bins", 1, ">= 2"),
    ("control", "n_actions", 1, ">= 2"),
    ("simulation", "dt", 0.0, "> 0"),
    ("arm", "m1", -1.0, "> 0"),
    ("arm", "l2", 0.0, "> 0"),
    ("wall", "stiffness", -5.0, "> 0"),
])
def test_out_of_range_names_key_value_and_range(section, key, value, allowed):
    (msg,) = problems_of({section: {key: value}})
    assert f"{section}.{key} = {value!r}" in msg and allowed in msg


@pytest.mark.parametrize("raw,needle", [
    ({"simulation": {"dt": 0.003}}, "must divide simulation.step_duration"),
    ({"wall": {"x2": 0.55}}, "wall.x2 = 0.55: must be > wall.x1 = 0.6"),
    ({"wall": {"x1": 0.9, "x2": 1.0}}, "cannot reach"),
    ({"episodes": {"start_x_min": 0.7}}, "in front of the wall"),
    ({"learning": {"velocity_bins": 1}}, "velocity_bins = 1"),
])
def test_cross_field_rules(raw, needle):
    assert any(needle in p for p in problems_of(raw))


def test_every_error_is_reported():
    probs = problems_of({"learning": {"alpha": 2, "gamma": 1}, "arm": {"m1": 0}, "foo": 1})
    assert len(probs) == 4


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("learning:\n  alpha: 0.1\n gamma: [0.9\n")
    (msg,) = problems_of(f)
    assert str(f) in msg and "line" in msg and "YAML syntax error" in msg


def test_fingerprint_tracks_physics_not_hyperparameters():
    a = load_experiment({})
    assert a.fingerprint() == load_experiment({}, ["learning.alpha=0.3"]).fingerprint()
    assert a.fingerprint() != load_experiment({}, ["wall.x1=0.55"]).fingerprint()


def test_explain_documents_every_key():
    text = explain()
    for key in ("stiffness", "terminal", "velocity_bins", "step_duration", "start_x_min"):
        assert key in text


def test_explain_of_a_spatial_experiment_documents_its_own_keys_only():
    from dataclasses import fields

    from clirun import invoke

    from forcerl_cli.config.spatial import SPATIAL_SECTIONS

    text = invoke("validate", "panda", "--explain").stdout
    for section, cls in SPATIAL_SECTIONS.items():
        assert f"\n{section}:" in text
        for f in fields(cls):
            assert f"  {f.name}: " in text, (section, f.name)
    assert "\narm:" not in text and "\nwall:" not in text


def test_an_override_the_learner_does_not_read_is_warned_not_dropped():
    from dataclasses import fields

    from clirun import invoke

    from forcerl_cli.config import LearningParams
    from forcerl_cli.config.spatial import SpatialLearningParams

    res = invoke("validate", "fast", "learning.algorithm=ppo", "learning.greedy_confidence=3",
                 "learning.gamma=0.5")
    assert res.exit_code == 0
    assert res.stderr.strip().splitlines() == [
        "warning: override 'learning.greedy_confidence=3': learning.greedy_confidence is read "
        "by the table (q_learning) only; learning.algorithm = 'ppo' ignores it"]
    res = invoke("validate", "fast", "learning.observation=continuous")
    assert "learning.observation is read by the SB3 learners only" in res.stderr
    res = invoke("validate", "panda", "learning.algorithm=sac", "control.actions=continuous",
                 "learning.tool_bin_width=0.1", "learning.success_bonus=2")
    assert res.stderr.count("warning: ") == 1 and "learning.tool_bin_width" in res.stderr
    for kind in (LearningParams, SpatialLearningParams):  # the sets name real keys
        assert {f.name for f in fields(kind)} >= kind.TABLE_ONLY | kind.SB3_ONLY


def test_config_built_in_python_is_checked():
    import dataclasses

    from forcerl_cli.config import LearningParams, WallParams

    with pytest.raises(ConfigError, match=r"learning.alpha = 2.0: must be in \(0, 1\]"):
        LearningParams(alpha=2.0)
    with pytest.raises(ConfigError, match="learning.terminal = 'stop': must be one of"):
        LearningParams(terminal="stop")
    with pytest.raises(ConfigError, match="wall.stiffness = 'stiff': must be a number"):
        WallParams(stiffness="stiff")
    cfg = ExperimentConfig()
    with pytest.raises(ConfigError, match="wall.x2 = 0.5: must be > wall.x1"):
        dataclasses.replace(cfg, wall=dataclasses.replace(cfg.wall, x2=0.5))
    with pytest.raises(ConfigError, match="seed = -1"):
        dataclasses.replace(cfg, seed=-1)
    assert WallParams(stiffness=20000).stiffness == 20000.0  # an int for a float is fine


def test_evaluation_during_training_turns_off_with_minus_one_on_either_kind():
    from forcerl_cli.config import EvaluationParams
    from forcerl_cli.config.spatial import SpatialEvaluationParams
    from forcerl_cli.evaluation.during_training import eval_interval

    for kind in (EvaluationParams, SpatialEvaluationParams):
        kind(eval_every=-1)
        with pytest.raises(ConfigError, match=r"eval_every = -2: must be >= 1, 0 \(auto\)"):
            kind(eval_every=-2)
    assert eval_interval(load_experiment("panda", ["evaluation.eval_every=-1"])) is None
