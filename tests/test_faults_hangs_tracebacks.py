"""Issue 19, hangs, bombs and tracebacks: each case as a user (or a hostile one) types it,
one line on stderr and exit 2, nothing left behind."""

import pytest
from clirun import invoke


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def one_line(result):
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    return lines[0]


# case 24: an output path with a newline (or any control character) is refused
@pytest.mark.parametrize("out", ["a\nb", "res\x1b[2Jults", "x\ty"])
def test_evaluate_out_refuses_control_characters(in_tmp, tiny, out):
    line = one_line(invoke("evaluate", "--experiment", tiny, "--starts", 2, "--out", out))
    assert "--out" in line and "control characters" in line
    assert sorted(p.name for p in in_tmp.iterdir()) == ["tiny.yaml"]


POLICIES = """\
import sys
def none(obs): return None
def text(obs): return "left"
def boom(obs): raise RuntimeError("bad weights")
def leave(obs): sys.exit(0)
class Bare:
    def predict(self, obs, deterministic=True): return 3
bare = Bare()
"""


# case 22: a Python policy that misbehaves is one line naming it, exit 2, and no empty folder
@pytest.mark.parametrize("attr,needle", [
    ("none", "returned None"), ("text", "returned 'left'"),
    ("boom", "raised RuntimeError: bad weights"), ("leave", "called sys.exit(0)"),
    ("bare", "predict() returned 3"),
])
def test_bad_python_policy_one_line_no_folder(in_tmp, tiny, attr, needle):
    (in_tmp / "pol.py").write_text(POLICIES)
    line = one_line(invoke("evaluate", "--experiment", tiny, "--policy", f"pol.py:{attr}",
                           "--observation", "continuous", "--starts", 2, "--out", "res"))
    assert needle in line
    assert not (in_tmp / "res").exists()


def test_python_policy_file_that_fails_to_load(in_tmp, tiny):
    (in_tmp / "broken.py").write_text("import sys\nsys.exit(3)\n")
    line = one_line(invoke("evaluate", "--experiment", tiny, "--policy", "broken.py:f",
                           "--starts", 2, "--out", "res"))
    assert "sys.exit(3)" in line and not (in_tmp / "res").exists()


def _journal(path, trials=3):
    """A real Optuna journal file with a study ``j`` of ``trials`` finished trials."""
    import optuna
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(study_name="j", storage=JournalStorage(
        JournalFileBackend(str(path))))
    study.optimize(lambda t: t.suggest_float("x", 0, 1), n_trials=trials)
    return path.read_bytes()


# case 23: a journal of random bytes, or with a torn last record, is one line naming the file
def test_journal_of_random_bytes_is_one_line(in_tmp):
    pytest.importorskip("optuna")
    (in_tmp / "j.log").write_bytes(bytes(range(256)) * 4)
    line = one_line(invoke("sweep", "show", "j", "--storage", "journal:j.log"))
    assert "j.log is not an Optuna journal file" in line


def test_journal_with_a_torn_last_record_says_how_to_recover(in_tmp):
    pytest.importorskip("optuna")
    from forcerl_cli.experiments.optuna_storage import open_storage

    data = _journal(in_tmp / "whole.log")
    keep = data.rindex(b"\n", 0, len(data) - 1) + 1  # the last record cut in half
    torn = data[: keep + (len(data) - keep) // 2]
    (in_tmp / "j.log").write_bytes(torn)
    line = one_line(invoke("sweep", "show", "j", "--storage", "journal:j.log"))
    assert "j.log: its last record is incomplete" in line
    assert f"truncate -s {keep} j.log" in line
    assert (in_tmp / "j.log").read_bytes() == torn  # nothing appended behind it
    # the advice works: cut off, the study opens with every trial but the torn change
    (in_tmp / "j.log").write_bytes(torn[:keep])
    import optuna

    study = optuna.load_study(study_name="j", storage=open_storage("journal:j.log"))
    assert len(study.trials) == 3


def test_journal_damaged_in_the_middle_names_the_line(in_tmp):
    pytest.importorskip("optuna")
    data = _journal(in_tmp / "whole.log").split(b"\n")
    data[2] = data[2][:10]
    (in_tmp / "j.log").write_bytes(b"\n".join(data))
    line = one_line(invoke("sweep", "show", "j", "--storage", "journal:j.log"))
    assert "j.log: line 3 is not a valid journal record" in line
