"""Where an experiment comes from: YAML files read through the safe loader, the built-in
presets, dotted ``key=value`` overrides, and ``forcerl validate --explain``
(``docs/experiments.md``).

``read_yaml`` and ``errors.suggest`` serve every file a user writes (experiments,
robustness suites, sweep spaces): one loader, one did-you-mean.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import fields
from importlib import resources
from pathlib import Path
from typing import Any

from forcerl_cli import safe_yaml
from forcerl_cli.config.experiment import ExperimentConfig
from forcerl_cli.config.fields import Factor
from forcerl_cli.config.sections import SB3_SECTION, SECTIONS, TOP_LEVEL, TOP_LEVEL_DOC
from forcerl_cli.config.spatial import SPATIAL_SECTIONS, SpatialConfig, is_spatial_mapping
from forcerl_cli.errors import ConfigError, suggest


def parse_overrides(overrides: Iterable[str]) -> list[tuple[list[str], Any, str]]:
    """``['learning.alpha=0.2', 'seed=3']`` -> [(path, value, text)]; values parsed as YAML."""
    out = []
    for text in overrides:
        if "=" not in text:
            raise ConfigError(f"override {text!r}: must be KEY=VALUE, e.g. learning.alpha=0.2")
        key, _, value = text.partition("=")
        try:
            parsed = safe_yaml.loads(value, f"override {text!r}") if value.strip() else None
        except safe_yaml.YamlRefusedError:
            raise
        except ConfigError:
            parsed = value
        out.append((key.strip().split("."), parsed, text))
    return out


def apply_overrides(raw: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a copy of ``raw`` with dotted ``key=value`` overrides applied."""
    raw = json.loads(json.dumps(raw, default=str)) if raw else {}
    problems = []
    sections = SPATIAL_SECTIONS if is_spatial_mapping(raw) else SECTIONS
    for path, value, text in parse_overrides(overrides):
        if len(path) == 1:
            if path[0] in sections:
                problems.append(f"override {text!r}: {path[0]} is a section; give "
                                f"{path[0]}.KEY=VALUE")
                continue
            if path[0] not in TOP_LEVEL:
                problems.append(f"override {text!r}: unknown key {path[0]!r}"
                                f"{suggest(path[0], list(TOP_LEVEL) + list(sections))}")
                continue
            raw[path[0]] = value
        elif (len(path) == 2 and (path[0] in sections or path[0] == SB3_SECTION)
              and not isinstance(raw.get(path[0]) or {}, dict)):
            # learning: 5 in the file: an override cannot set a key in it
            problems.append(f"override {text!r}: {path[0]} = {raw[path[0]]!r} in the file is "
                            "not a mapping of keys")
        elif len(path) == 2 and path[0] == SB3_SECTION:
            sec = raw.setdefault(SB3_SECTION, {}) or {}
            raw[SB3_SECTION] = sec
            sec[path[1]] = value
        elif len(path) == 2:
            section, key = path
            if section not in sections:
                problems.append(f"override {text!r}: unknown section {section!r}"
                                f"{suggest(section, [*sections, SB3_SECTION])}")
                continue
            names = [f.name for f in fields(sections[section])]
            if key not in names:
                problems.append(f"override {text!r}: unknown key {section}.{key}"
                                f"{suggest(key, names)}")
                continue
            sec = raw.setdefault(section, {}) or {}
            raw[section] = sec
            sec[key] = value
        else:
            problems.append(f"override {text!r}: keys have the form section.key or a top-level "
                            "name")
    if problems:
        raise ConfigError(problems)
    return raw


def preset_names() -> list[str]:
    return sorted(p.stem for p in Path(str(resources.files("forcerl_cli") / "presets"))
                  .glob("*.yaml"))


def resolve_experiment(name: str | Path) -> Path:
    """A file path as given, or a built-in preset's path for a bare preset name.

    A bare name (no folder, no suffix) that is a preset's is the preset, even where a file
    or folder of that name exists here (``cd runs && forcerl train fast``: runs/fast/ is
    the preset's runs, not an experiment); ``./fast`` names the file."""
    path = Path(name)
    bare = path.suffix == "" and len(path.parts) == 1 and os.sep not in str(name) \
        and "/" not in str(name)
    if bare and path.name in preset_names():
        return preset_path(path.name)
    return path


def read_yaml(path: str | Path, holds: str = "a mapping of sections",
              kind: str = "experiment file") -> dict[str, Any]:
    """Parse a YAML file a user wrote through the safe loader (``safe_yaml``): an experiment
    file, or the ``kind`` of file that holds ``holds`` (a suite, a space).  A missing file,
    a syntax error (with its line) or anything but a mapping is one ``ConfigError`` line."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = f.read(safe_yaml.MAX_BYTES + 1)
    except FileNotFoundError:
        presets = (f" (built-in presets: {', '.join(preset_names())})"
                   if kind == "experiment file" else "")
        raise ConfigError(f"{path}: no such {kind}{presets}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    raw = safe_yaml.loads(safe_yaml.decode(data, str(path)), str(path))
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: the file must hold {holds}, got {raw!r}")
    return raw


DEFAULT_PRESET = "recommended"


def preset_path(name: str) -> Path:
    """Path of a preset shipped inside the package (``recommended``, ``thesis``, ...)."""
    return Path(str(resources.files("forcerl_cli") / "presets" / f"{name}.yaml"))


def load_experiment(
    path_or_mapping: str | Path | Mapping[str, Any] | None = None,
    overrides: Iterable[str] = (),
) -> ExperimentConfig | SpatialConfig:
    """Load, override and validate an experiment (planar, or spatial: a file with a
    ``scene`` section, ``config.spatial``).

    Parameters
    ----------
    path_or_mapping : a YAML file, an already parsed mapping, or None for the built-in
        default (``recommended``).
    overrides : dotted ``key=value`` strings, e.g. ``("learning.alpha=0.2", "seed=3")``.
    """
    if path_or_mapping is None:
        path_or_mapping = preset_path(DEFAULT_PRESET)
    if isinstance(path_or_mapping, Mapping):
        raw, source = dict(path_or_mapping), "<mapping>"
    else:
        path_or_mapping = resolve_experiment(path_or_mapping)
        raw, source = read_yaml(path_or_mapping), str(path_or_mapping)
    overrides = list(overrides)
    if is_spatial_mapping(raw) and not isinstance(path_or_mapping, Mapping):
        raw = _model_path_resolved(raw, Path(path_or_mapping).parent)  # the file's own
    raw = apply_overrides(raw, overrides)
    if "name" not in raw and not isinstance(path_or_mapping, Mapping):
        raw["name"] = Path(path_or_mapping).stem
    kind: Any = ExperimentConfig
    if is_spatial_mapping(raw):
        kind = SpatialConfig
        raw = _model_path_resolved(raw, None)  # an override's: from the working directory
    try:
        return kind.from_mapping(raw, source=source)
    except ConfigError as exc:
        raise ConfigError([_blame_override(p, source, overrides) for p in exc.problems]
                          ) from None


def ignored_overrides(cfg: ExperimentConfig | SpatialConfig, overrides: Iterable[str]
                      ) -> list[str]:
    """One line per override that the experiment's learner does not read: a table-only
    ``learning`` key with an SB3 algorithm, or an SB3-only one (the planar
    ``learning.observation``) with the table, so that the CLI warns instead of dropping it
    (an ``sb3`` section with the table is refused on load)."""
    algorithm = cfg.learning.algorithm
    table = algorithm == "q_learning"
    kind = type(cfg.learning)
    out = []
    for text in overrides:
        key = text.partition("=")[0].strip()
        section, _, name = key.partition(".")
        if not table and section == "learning" and name in kind.TABLE_ONLY:
            out.append(f"override {text!r}: {key} is read by the table (q_learning) only; "
                       f"learning.algorithm = {algorithm!r} ignores it")
        elif table and section == "learning" and name in kind.SB3_ONLY:
            out.append(f"override {text!r}: {key} is read by the SB3 learners only; "
                       "learning.algorithm = 'q_learning' ignores it")
    return out


def _model_path_resolved(raw: dict[str, Any], base: Path | None) -> dict[str, Any]:
    """``raw`` with a relative ``scene.model`` file made absolute: taken from the experiment
    file's folder (``base``), else the working directory, so that a run folder's config.yaml
    names the same file from wherever it is resumed."""
    scene = raw.get("scene")
    model = scene.get("model") if isinstance(scene, Mapping) else None
    if not isinstance(model, str) or ":" in model.split("/")[0] or not model.endswith(".xml"):
        return raw
    path = Path(model).expanduser()
    if not path.is_absolute():
        path = (base or Path.cwd()) / path
    return {**raw, "scene": {**scene, "model": str(path.resolve())}}


def _blame_override(problem: str, source: str, overrides: list[str]) -> str:
    """A problem with a key an override set names that override, not the file."""
    rest = problem.removeprefix(f"{source}: ")
    for text in reversed(overrides):
        key = text.partition("=")[0].strip()
        # the key's own problem, or a rule between keys that names it ("x2 must be > x1")
        if re.search(rf"(^|[\s(]){re.escape(key)}( = |[;\s]|$)", rest):
            return f"override {text!r}: {rest}"
    return problem


def explain(spatial: bool = False) -> str:
    """Every key with its default and documentation, for ``forcerl validate --explain``: of a
    planar experiment, or of a spatial one (``spatial``)."""
    kind, sections = (SpatialConfig, SPATIAL_SECTIONS) if spatial else (ExperimentConfig,
                                                                         SECTIONS)
    lines = []
    for key in TOP_LEVEL:
        default = getattr(kind(), key)
        lines.append(f"{key}: {default!r}\n    {TOP_LEVEL_DOC[key]}")
    for section, cls in sections.items():
        lines.append(f"\n{section}:  # {cls.__doc__}")
        for f in fields(cls):
            choices = f.metadata.get("choices")
            extra = f" (one of: {', '.join(choices)})" if choices else ""
            default = f.default.as_yaml() if isinstance(f.default, Factor) else f.default
            lines.append(f"  {f.name}: {default!r}\n      {f.metadata['doc']}{extra}")
    lines.append("\nsb3:  # hyperparameters of an SB3 learner (learning.algorithm dqn, ppo, "
                 "a2c, sac or td3): keywords of its constructor; defaults in "
                 "forcerl_cli/sb3_params.py (DEFAULTS; SB3's own in space)")
    return "\n".join(lines)
