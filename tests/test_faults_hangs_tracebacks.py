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
