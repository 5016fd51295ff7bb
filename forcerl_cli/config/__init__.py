"""Experiment configuration: frozen dataclasses built from YAML, strictly validated.

An experiment file has the sections ``arm``, ``wall``, ``control``, ``simulation``,
``learning``, ``episodes``, ``evaluation`` and ``perturbation`` plus the top-level keys
``name`` and ``seed``.  Every field carries its documentation, unit and allowed range in its
metadata, so that ``forcerl validate --explain`` and the error messages are generated from
one place.

Every section validates itself on construction (``__post_init__``: types, choices,
ranges; ``ExperimentConfig`` adds the cross-field rules), so a config built in Python, or
changed with ``dataclasses.replace``, is checked as strictly as a file.

The package, one job a module: ``fields`` (a field's value: coercion and checks),
``sections`` (the section dataclasses), ``spatial`` (``SpatialConfig``: a robot
from its MJCF in 3-D, its sections and rules), ``experiment`` (``ExperimentConfig``: the
cross-field rules, export, fingerprint), ``loading`` (files, presets, overrides,
``--explain``).  Everything is imported from here: ``from forcerl_cli.config import ...``.
"""

from forcerl_cli.config.experiment import ExperimentConfig, perturbation_problems
from forcerl_cli.config.fields import MAX_INT, Factor, field_types, name_problem
from forcerl_cli.config.loading import (
    DEFAULT_PRESET,
    apply_overrides,
    explain,
    load_experiment,
    parse_overrides,
    preset_names,
    preset_path,
    read_yaml,
    resolve_experiment,
)
from forcerl_cli.config.sections import (
    FINGERPRINT_LEARNING_KEYS,
    FINGERPRINT_SECTIONS,
    SB3_SECTION,
    SECTIONS,
    TOP_LEVEL,
    TOP_LEVEL_DOC,
    ArmParams,
    ControlParams,
    EpisodeParams,
    EvaluationParams,
    LearningParams,
    PerturbationParams,
    SimParams,
    WallParams,
)
from forcerl_cli.config.spatial import SpatialConfig, is_spatial
from forcerl_cli.errors import ConfigError, suggest

__all__ = [
    "DEFAULT_PRESET", "FINGERPRINT_LEARNING_KEYS", "FINGERPRINT_SECTIONS", "MAX_INT",
    "SB3_SECTION", "SECTIONS", "TOP_LEVEL", "TOP_LEVEL_DOC", "ArmParams", "ConfigError",
    "ControlParams", "EpisodeParams", "EvaluationParams", "ExperimentConfig", "Factor",
    "LearningParams", "PerturbationParams", "SimParams", "SpatialConfig", "WallParams",
    "apply_overrides",
    "explain", "field_types", "load_experiment", "name_problem", "parse_overrides",
    "is_spatial", "perturbation_problems", "preset_names", "preset_path", "read_yaml",
    "resolve_experiment", "suggest",
]
