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


# an output path with a newline (or any control character) is refused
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


# a Python policy that misbehaves is one line naming it, exit 2, and no empty folder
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


# a journal of random bytes, or with a torn last record, is one line naming the file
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


def _bomb(data, extra=2 << 30):
    """A zstd frame of ``data`` and ``extra`` zero bytes (65 KB for 2 GiB) whose header says
    its whole size: what a bomb hides behind a chunk header that claims ``len(data)``."""
    import io

    import zstandard

    buf = io.BytesIO()
    with zstandard.ZstdCompressor(level=1).stream_writer(buf, size=len(data) + extra,
                                                         closefd=False) as w:
        w.write(data)
        zero = bytes(16 << 20)
        for _ in range(extra // len(zero)):
            w.write(zero)
    return buf.getvalue()


def _traced_run(tmp_path, monkeypatch, tiny, compress=None):
    import json

    import zstandard

    if compress is not None:
        monkeypatch.setattr(zstandard, "compress", compress)
    res = invoke("train", tiny, "--json", "--runs-dir", tmp_path / "runs")
    monkeypatch.undo()
    assert res.exit_code == 0, res.output
    from pathlib import Path

    return Path(json.loads(res.stdout)["run_dir"]) / "train.mcap"


def _replay_peak(path):
    """``forcerl replay PATH`` as its own process: (CompletedProcess, its peak RSS [bytes])."""
    import subprocess
    import sys

    from clirun import ENV

    wrapper = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]); "
               "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024); "
               "sys.exit(r.returncode)")
    res = subprocess.run([sys.executable, "-c", wrapper, sys.executable, "-m", "forcerl_cli",
                          "replay", str(path)], env=ENV, capture_output=True, text=True,
                         timeout=300)
    return res, int(res.stdout.strip().splitlines()[-1])


# a zstd bomb is refused before its decompressed bytes are allocated
@pytest.mark.slow
def test_mcap_zstd_bomb_is_refused_before_it_is_allocated(in_tmp, monkeypatch, tiny):
    import zstandard

    real = zstandard.compress
    first = []

    def bomb_first(data, *args, **kwargs):
        first.append(len(data))
        return _bomb(data) if len(first) == 1 else real(data, *args, **kwargs)

    path = _traced_run(in_tmp, monkeypatch, tiny, bomb_first)
    assert path.stat().st_size < 1 << 20 and first
    res, peak = _replay_peak(path)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "decompresses to more than" in lines[0], res.stderr
    assert peak < 1 << 30  # the 2 GiB the frame claims were never allocated


@pytest.mark.slow
def test_mcap_chunk_claiming_gigabytes_is_refused(in_tmp, monkeypatch, tiny):
    import struct

    from mcap.reader import make_reader

    path = _traced_run(in_tmp, monkeypatch, tiny)
    with open(path, "rb") as f:
        first = min(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    data = bytearray(path.read_bytes())
    struct.pack_into("<Q", data, first + 9 + 16, 4_400_000_000)
    path.write_bytes(bytes(data))
    res, peak = _replay_peak(path)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert "a chunk claims 4.1 GiB decompressed" in res.stderr
    assert peak < 1 << 30


# replay of a valid MCAP whose protobuf message is garbage is one line
def test_replay_of_a_bad_protobuf_message_is_one_line(in_tmp, monkeypatch, tiny):
    from forcerl_cli.io import mcap_writer

    monkeypatch.setattr(mcap_writer, "encode_message", lambda schema, values: b"\x0a\xff\xff")
    res = invoke("evaluate", "--experiment", tiny, "--start", "1,1", "--out", "res")
    monkeypatch.undo()
    assert res.exit_code == 0, res.output
    trace = next(in_tmp.glob("res/eval/*/eval.mcap"))
    line = one_line(invoke("replay", trace))
    assert "eval.mcap: corrupt" in line and "protobuf" in line


# an override into a section the file gives as a scalar is one line
@pytest.mark.parametrize("section,override", [("learning", "learning.alpha=0.2"),
                                              ("sb3", "sb3.learning_rate=0.001")])
def test_override_into_a_scalar_section_is_one_line(in_tmp, section, override):
    (in_tmp / "five.yaml").write_text(f"name: five\n{section}: 5\n")
    line = one_line(invoke("validate", "five.yaml", override))
    assert f"{section} = 5 in the file is not a mapping of keys" in line


# a bare preset name is the preset, even beside a folder (or file) of that name
def test_preset_name_wins_over_a_folder_of_that_name(in_tmp):
    (in_tmp / "fast").mkdir()  # cd runs && forcerl validate fast: runs/fast/ holds its runs
    res = invoke("validate", "fast")
    assert res.exit_code == 0 and "# fast: valid" in res.stdout, res.output
    (in_tmp / "fast").rmdir()
    (in_tmp / "fast").write_text("name: mine\n")
    assert "# fast: valid" in invoke("validate", "fast").stdout
    mine = invoke("validate", "./fast")  # a path names the file
    assert mine.exit_code == 0 and "# mine: valid" in mine.stdout, mine.output


SIGINT_DURING_IMPORT = """\
import os, signal, sys, time


class CtrlC:  # a real SIGINT while the command imports forcerl_cli.cli.main
    def find_spec(self, name, path=None, target=None):
        if name == "forcerl_cli.cli.main":
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        return None


sys.meta_path.insert(0, CtrlC())
"""


# Ctrl-C while the console entry point still imports: one line, exit 130
@pytest.mark.parametrize("how", ["script", "module"])
def test_ctrl_c_during_the_imports_is_one_line_exit_130(tmp_path, how):
    import os
    import shutil
    import signal
    import subprocess
    import sys
    from pathlib import Path

    from clirun import ENV

    (tmp_path / "sitecustomize.py").write_text(SIGINT_DURING_IMPORT)
    script = shutil.which("forcerl", path=str(Path(sys.executable).parent))
    assert script is not None
    cmd = [script, "--help"] if how == "script" else [sys.executable, "-m", "forcerl_cli",
                                                      "--help"]
    env = dict(ENV, PYTHONPATH=os.pathsep.join([str(tmp_path), ENV.get("PYTHONPATH", "")]))
    def ctrl_c_as_at_a_terminal() -> None:
        # a shell starts background jobs with SIGINT ignored, and a child keeps an ignored
        # signal ignored: the command must see SIGINT as a user at a terminal does
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120,
                         cwd=tmp_path, preexec_fn=ctrl_c_as_at_a_terminal)
    assert res.returncode == 130, (res.returncode, res.stderr)
    assert res.stderr.strip().splitlines() == [
        "error: interrupted (Ctrl-C) while starting; nothing was done"], res.stderr
    assert res.stdout == ""


# a valid but almost empty start region is refused at validation, before any kernel
@pytest.mark.parametrize("command", ["validate", "train", "evaluate"])
def test_almost_empty_start_region_is_refused(in_tmp, tiny, command):
    from clirun import cli

    args = ([command, tiny] if command != "evaluate" else
            [command, "--experiment", tiny, "--starts", 2, "--out", "res"])
    res = cli(*args, "episodes.start_x_min=0.5999999999999", cwd=in_tmp, timeout=120) \
        if command != "evaluate" else None
    if res is None:  # evaluate takes no overrides: the file says it
        exp = in_tmp / "narrow.yaml"
        exp.write_text(tiny.read_text() + "  start_x_min: 0.5999999999999\n")
        res = cli(command, "--experiment", exp, "--starts", 2, "--out", "res", cwd=in_tmp,
                  timeout=120)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert "too small to sample" in lines[0] and "episodes.start_x_min" in lines[0]
    assert not (in_tmp / "runs").exists() and not (in_tmp / "res").exists()


NAN_RESET = """\
import numpy as np
from forcerl_cli import load_experiment
from forcerl_cli.envs.wallpush import WallPushEnv
from forcerl_cli.errors import SimulationError
from forcerl_cli.sim import kernels

env = WallPushEnv(load_experiment("fast"))
env.reset(seed=1)
{edit}
try:
    env.reset()
except SimulationError as exc:
    print("refused:", exc)
"""


# every compiled sampling loop is bounded: NaN params, or a region too small, in reset
@pytest.mark.parametrize("edit", [
    "env.params[:] = np.nan",
    "env.params[kernels.P_START_XMIN] = env.params[kernels.P_X1] - 1e-13",
])
def test_env_reset_with_unsamplable_params_raises(tmp_path, edit):
    import subprocess
    import sys

    from clirun import ENV

    res = subprocess.run([sys.executable, "-c", NAN_RESET.format(edit=edit)], env=ENV,
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("refused: no random start found in 1,000,000 draws")


def test_python_sampler_is_bounded_too(tiny):
    import copy

    import numpy as np

    from forcerl_cli import load_experiment
    from forcerl_cli.errors import SimulationError
    from forcerl_cli.rl.task import sample_start

    cfg, ep = copy.copy(load_experiment(tiny)), None  # past validation, by force
    ep = copy.copy(cfg.episodes)
    object.__setattr__(ep, "start_x_min", float("nan"))
    object.__setattr__(cfg, "episodes", ep)
    with pytest.raises(SimulationError, match="no random start found"):
        sample_start(cfg, np.random.default_rng(0))


# the other output paths of the command line refuse control characters too
@pytest.mark.parametrize("args", [["robustness", "somerun", "--out", "a\nb"],
                                  ["sweep", "best", "s", "--out", "a\nb.yaml"],
                                  ["replay", "x.mcap", "--rrd", "a\x1bb.rrd"]])
def test_other_output_paths_refuse_control_characters(in_tmp, args):
    line = one_line(invoke(*args))
    assert "control characters are not allowed" in line
    assert list(in_tmp.iterdir()) == []


def test_journal_of_json_that_is_not_optuna_is_one_line(in_tmp):
    pytest.importorskip("optuna")
    (in_tmp / "j.log").write_text('[1, 2]\n{"a": 1}\n')
    line = one_line(invoke("sweep", "show", "j", "--storage", "journal:j.log"))
    assert "j.log is not an Optuna journal file" in line


def test_start_region_shrunk_by_the_wall_offset_is_refused(in_tmp):
    (in_tmp / "shifted.yaml").write_text(
        "name: shifted\nepisodes:\n  start_x_min: 0.55\nperturbation:\n"
        "  wall_x_offset: [-0.0499999999999, 0.0]\n")
    line = one_line(invoke("validate", "shifted.yaml"))
    assert "wall.x1 + perturbation.wall_x_offset = 0.5500000000001) is too small" in line
