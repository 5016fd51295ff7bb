"""Every file a user writes goes through one loader and one did-you-mean; library errors
name fields, and the CLI shows them as its options (docs/architecture.md)."""

import pytest
from clirun import invoke

from forcerl_cli.cli.common import option_for
from forcerl_cli.errors import (
    CheckpointError,
    ConfigError,
    DatabaseError,
    EvaluationError,
    StorageError,
    error_lines,
    suggest,
)
from forcerl_cli.evaluation.robustness import load_suite
from forcerl_cli.experiments.eval_request import PolicySpec, checked_start
from forcerl_cli.experiments.space import load_space


def test_suggest_is_the_nearest_name_never_the_key_itself():
    assert suggest("aplha", ["alpha", "gamma"]) == "; did you mean 'alpha'?"
    assert suggest("alpha", ["alpha"]) == "; valid keys: "
    assert suggest("zzz", ["alpha", "gamma"]) == "; valid keys: alpha, gamma"
    assert suggest("zzz", ["alpha"], "") == ""


@pytest.mark.parametrize("text, needle", [
    ("factors: &a\n  delay: [0]\nname: *a\n", "alias *a refused"),
    ("factors:\n  delay: [0]\n  delay: [20]\n", "delay"),
    ("[1, 2]\n", "the file must hold a suite"),
    ("factors:\n  delay: [0]\nnmae: x\n", "unknown key 'nmae'; did you mean 'name'?"),
])
def test_a_suite_is_read_through_the_safe_loader(tmp_path, text, needle):
    path = tmp_path / "suite.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_suite(path)
    assert needle in str(info.value) and len(info.value.problems) == 1


def test_a_missing_suite_or_space_file_says_which_kind(tmp_path):
    with pytest.raises(ConfigError, match="no such suite file$"):
        load_suite(tmp_path / "none.yaml")
    with pytest.raises(ConfigError, match="no such space file$"):
        load_space(tmp_path / "none.yaml", {})


def test_a_space_is_read_through_the_safe_loader(tmp_path):
    path = tmp_path / "space.yaml"
    path.write_text("learning.alpha: &a {low: 0.1, high: 0.5}\nlearning.gamma: *a\n")
    with pytest.raises(ConfigError, match=r"alias \*a refused"):
        load_space(path, {})


def test_errors_name_fields_and_the_cli_shows_flags():
    exc = EvaluationError("hold_force inf: must be a finite number [N]", field="hold_force")
    assert str(exc).startswith("hold_force inf")
    assert error_lines(exc, option_for) == ["error: --hold-force inf: must be a finite "
                                            "number [N]"]
    exc = EvaluationError("start evaluates one start; use n_starts", field="start",
                          also=("n_starts",))
    assert error_lines(exc, option_for) == ["error: --start evaluates one start; use --starts"]


def test_a_request_is_parsed_once_at_the_edge():
    assert PolicySpec.parse("constant:90").policy(37).kind == "constant"
    spec = PolicySpec.parse("pkg/mine.py:act")
    assert spec.python and spec.name == "mine.act" and spec.policy(37).kind == "mine.act"
    with pytest.raises(EvaluationError) as info:
        PolicySpec.parse("constant:x")
    assert info.value.field == "policy"
    assert checked_start("1, 2") == (1.0, 2.0)
    with pytest.raises(EvaluationError) as info:
        checked_start("1,inf")
    assert info.value.field == "start" and str(info.value).startswith("start '1,inf'")


def test_the_cli_names_the_flag_of_a_bad_field():
    r = invoke("evaluate", "--experiment", "fast", "--start", "1,inf")
    assert r.exit_code == 2
    assert r.stderr == "error: --start '1,inf': the angles must be finite numbers [rad]\n"


def test_one_storage_error_per_meaning():
    assert not issubclass(DatabaseError, StorageError)
    assert issubclass(StorageError, CheckpointError)


def test_every_problem_of_a_suite_or_space_at_once(tmp_path):
    suite = tmp_path / "suite.yaml"
    suite.write_text("factors:\n  wall_tlit: [1]\n  delay: x\nnmae: s\n")
    with pytest.raises(ConfigError) as info:
        load_suite(suite)
    assert len(info.value.problems) == 3
    space = tmp_path / "space.yaml"
    space.write_text("learning.alpah: {low: 0.1, high: 0.5}\nseed: {low: 1, high: 2}\n")
    with pytest.raises(ConfigError) as info:
        load_space(space, {})
    assert len(info.value.problems) == 2
    assert error_lines(info.value, option_for)[1].endswith("every seed listed by --seeds)")
