import os

import pytest

os.environ.setdefault("RERUN", "off")

from forcerl_cli import load_experiment  # noqa: E402


@pytest.fixture
def thesis():
    return load_experiment("experiments/thesis.yaml")


@pytest.fixture
def tiny(tmp_path):
    """A small experiment file for CLI runs."""
    path = tmp_path / "tiny.yaml"
    path.write_text("name: tiny\nseed: 1\nepisodes:\n  count: 20\n  steps: 5\n")
    return path
