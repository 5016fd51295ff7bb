"""Every file is untrusted input: crafted npz, YAML, CSV, JSON and MCAP files end in exit 2
with one line, never a traceback or a signal; names, numbers and sizes from the command line
are checked; an edited run is refused naming the changed keys."""

import io
import json
import math
import shutil
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from clirun import invoke
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from forcerl_cli.errors import CheckpointError, ForcerlError
from forcerl_cli.io import storage
from forcerl_cli.io.mcap_reader import read_trace
from forcerl_cli.learners import qtable
from forcerl_cli.learners.tabular import TabularLearner
from forcerl_cli.rl.learning import AgentState
from forcerl_cli.runs.training import SinkError, StepSink, train_new

SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])



def exit_2_one_line(res, lines=1):
    """Exit 2 and one ``error:`` line (a traceback would be an exception, a signal a crash)."""
    assert res.exit_code == 2, (res.exit_code, res.output, res.exception)
    err = res.stderr.strip().splitlines()
    assert len(err) == lines and all(e.startswith("error: ") for e in err), res.stderr
    return err[0]


def clean_or_one_line(res):
    if res.exit_code == 0:
        return None
    return exit_2_one_line(res)


@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("base")
    exp = root / "exp.yaml"
    exp.write_text("name: exp\nseed: 3\nlearning:\n  replay_sweeps: 1\nepisodes:\n"
                   "  count: 30\n  steps: 6\nsimulation:\n  step_duration: 0.5\n")
    res = invoke("train", exp, "--json", "--runs-dir", root / "runs")
    assert res.exit_code == 0, res.output
    return Path(json.loads(res.stdout)["run_dir"])


def fresh(base_run, tmp_path):
    """A pristine copy of the base run (hypothesis reuses a test's fixtures)."""
    d = tmp_path / "run"
    shutil.rmtree(d, ignore_errors=True)
    shutil.copytree(base_run, d)
    return d


@pytest.fixture
def run(base_run, tmp_path):
    return fresh(base_run, tmp_path)


def npz_members(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def write_npz(path, members):
    buf = io.BytesIO()
    np.savez(buf, **members)
    path.write_bytes(buf.getvalue())


# -- crafted Q-tables -------------------------------------------------------------------
KEYS = ["Q", "visits", "guide", "episodes_done", "transitions", "rng_state", "filtered",
        "format_version", "config_fingerprint", "resume_config", "substeps"]
VALUES = st.sampled_from([
    "nan", "inf", "neg", "huge", "wrong_shape", "scalar", "float32", "int8", "bool",
    "string", "empty", "big_dim", "object_header"])


def craft(original: np.ndarray, how: str) -> np.ndarray:
    a = np.array(original)
    if how == "nan":
        return np.full(a.shape, np.nan) if a.ndim else np.array(np.nan)
    if how == "inf":
        return np.full(a.shape, np.inf) if a.ndim else np.array(np.inf)
    if how == "neg":
        return np.full(a.shape, -1, dtype=np.int64)
    if how == "huge":
        return np.full(a.shape, 10**6, dtype=np.int64)
    if how == "wrong_shape":
        return np.zeros((3, 7))
    if how == "scalar":
        return np.array(5)
    if how == "float32":
        return a.astype(np.float32) if a.dtype.kind in "fiu" else np.array(1.5, np.float32)
    if how == "int8":
        return np.ones(a.shape, np.int8)
    if how == "bool":
        return np.ones(a.shape, bool)
    if how == "string":
        return np.array("{not json")
    if how == "empty":
        return np.zeros((0,))
    if how == "big_dim":
        return np.zeros((1, 1))  # header edited below to claim 10**12 rows
    raise AssertionError(how)


@SETTINGS
@given(key=st.sampled_from(KEYS), how=VALUES, command=st.sampled_from(["resume", "evaluate"]))
@pytest.mark.slow
def test_crafted_qtables_exit_2_with_one_line(base_run, tmp_path, key, how, command):
    run = fresh(base_run, tmp_path)
    qt = run / "qtable.npz"
    members = npz_members(qt)
    if how == "object_header":
        write_npz(qt, members)
        data = qt.read_bytes().replace(b"'descr': '<f8'", b"'descr': '|O'", 1)
        qt.write_bytes(data)
    else:
        members[key] = craft(members[key], how)
        write_npz(qt, members)
        if how == "big_dim":
            raw = io.BytesIO(qt.read_bytes())
            out = io.BytesIO()
            with zipfile.ZipFile(raw) as zin, zipfile.ZipFile(out, "w") as zout:
                for item in zin.infolist():
                    body = zin.read(item)
                    if item.filename == f"{key}.npy":
                        body = body.replace(b"(1, 1)", b"(1000000000000, 1)")
                    zout.writestr(item, body)
            qt.write_bytes(out.getvalue())
    args = ["resume", run, "-n", "2", "--no-trace"] if command == "resume" else \
        ["evaluate", run, "--starts", "2"]
    t0 = time.monotonic()
    res = invoke(*args)
    assert time.monotonic() - t0 < 60
    line = clean_or_one_line(res)
    if line is None:  # accepted: the values must then have been valid ones
        with np.load(qt, allow_pickle=False) as z:
            assert np.isfinite(z["Q"]).all() and (z["visits"] >= 0).all()
            assert ((z["guide"] >= 0) & (z["guide"] < 37)).all()


def test_guide_of_a_million_is_refused_before_any_kernel(run):
    members = npz_members(run / "qtable.npz")
    members["guide"] = np.full(members["guide"].shape, 10**6, dtype=np.int64)
    write_npz(run / "qtable.npz", members)
    for args in (["resume", run, "-n", "5", "--no-trace"], ["evaluate", run]):
        line = exit_2_one_line(invoke(*args))
        assert "guide holds actions outside [0, 37)" in line


# -- crafted YAML -----------------------------------------------------------------------
YAML_PIECES = st.sampled_from([
    "name: x\n", "seed: 1\n", "seed: -4\n", "seed: 1e30\n", "learning:\n  alpha: 0.3\n",
    "learning:\n  alpha: .nan\n", "learning:\n  alpha: 0.3\n  alpha: 0.4\n",
    "a: &a [1, 2]\nb: *a\n", "x: [[[[[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]]]]]]\n",
    "wall: {x1: 0.6, x2: 0.5}\n", "arm: [1, 2]\n", "? [1, 2]\n: 3\n",
    "episodes:\n  count: 1e40\n", "learning:\n  velocity_bins: 2000\n",
    "name: ../../etc\n", "name: \"a\\nb\"\n", "!!python/object:os.system\n", ": :\n",
    "\t- x\n", "learning: 3\n", "'unclosed\n", "seed: 1\nseed: 2\n"])


@SETTINGS
@given(pieces=st.lists(YAML_PIECES, min_size=1, max_size=4), garbage=st.binary(max_size=8))
def test_crafted_yaml_files_exit_2_with_error_lines_only(tmp_path, pieces, garbage):
    path = tmp_path / "crafted.yaml"
    path.write_bytes("".join(pieces).encode() + garbage)
    t0 = time.monotonic()
    res = invoke("validate", path)
    assert time.monotonic() - t0 < 30  # no alias bomb, no runaway
    assert res.exit_code in (0, 2), (res.exit_code, res.output, res.exception)
    if res.exit_code == 2:
        err = res.stderr.strip().splitlines()
        assert err and all(e.startswith("error: ") for e in err), res.stderr


def test_alias_bomb_duplicate_keys_non_utf8_and_depth_are_refused(tmp_path):
    bomb = "a: &a [x,x,x,x,x,x,x,x,x]\n" + "".join(
        f"{c}: &{c} [*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p}]\n"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True))
    cases = {"bomb": (bomb.encode(), "alias"),
             "dup": (b"learning:\n  alpha: 0.2\n  alpha: 0.3\n", "duplicate key 'alpha'"),
             "latin1": (b"name: caf\xe9\n", "not UTF-8"),
             "deep": (b"x: " + b"[" * 200 + b"]" * 200 + b"\n", "nested deeper")}
    for name, (data, needle) in cases.items():
        path = tmp_path / f"{name}.yaml"
        path.write_bytes(data)
        assert len(data) < 400 or name == "deep"
        line = exit_2_one_line(invoke("validate", path))
        assert needle in line and str(path) in line


def test_crafted_config_yaml_in_a_run_folder(run):
    (run / "config.yaml").write_bytes(b"learning:\n  alpha: 0.2\n  alpha: 0.3\n")
    assert "duplicate key" in exit_2_one_line(invoke("resume", run, "-n", "2"))
    (run / "config.yaml").write_bytes(b"\xff\xfe")
    assert "not UTF-8" in exit_2_one_line(invoke("evaluate", run))


# -- run.json, episodes.csv, MCAP ---------------------------------------------------------
@SETTINGS
@given(text=st.sampled_from([
    "", "[]", "null", "{", '{"episodes_done": "x"}', '{"episodes_done": -3}',
    '{"status": 5}', '{"train_seconds": NaN}', '{"seed": true}', "[" * 10000]),
    extra=st.binary(max_size=4))
def test_crafted_run_json(base_run, tmp_path, text, extra):
    run = fresh(base_run, tmp_path)
    (run / "run.json").write_bytes(text.encode() + extra)
    clean_or_one_line(invoke("resume", run, "-n", "1", "--no-trace"))


@SETTINGS
@given(rows=st.lists(st.sampled_from([
    "1,0.5,0.1,0.1,0.9,6,0", "x,y", "2,nan,0,0,0,6,0", "3,0.1,0.1,0.1,0.9,6", "",
    "9,0.1,0.1,0.1,0.9,6,0", "1,0.5,0.1,0.1,0.9,6,0,7", "\xff"]), max_size=5),
    header=st.sampled_from(["episode,mean_reward,filtered,filtered_heavy,epsilon,steps,success",
                            "a,b", ""]))
def test_crafted_episodes_csv_reads_or_refuses(tmp_path, rows, header):
    (tmp_path / "episodes.csv").write_bytes("\n".join([header, *rows]).encode("utf-8", "replace"))
    try:
        cols = storage.read_episodes(tmp_path)
    except CheckpointError as exc:
        assert "\n" not in str(exc)
        return
    n = len(cols["episode"])
    assert np.array_equal(cols["episode"], np.arange(1, n + 1))
    assert all(np.isfinite(v).all() for v in cols.values())


def test_episode_rows_short_of_the_checkpoint_are_refused(run):
    lines = (run / "episodes.csv").read_text().splitlines(keepends=True)
    (run / "episodes.csv").write_text("".join(lines[:10]))
    line = exit_2_one_line(invoke("evaluate", run, "--starts", "2"))
    assert "9 episode rows" in line and "episodes_done = 30" in line


@SETTINGS
@given(cut=st.integers(0, 10_000), flip=st.integers(0, 10_000), byte=st.integers(0, 255))
def test_crafted_mcap_traces(base_run, tmp_path, cut, flip, byte):
    data = bytearray((base_run / "train.mcap").read_bytes())
    if flip < len(data):
        data[flip] = byte
    path = tmp_path / "crafted.mcap"
    path.write_bytes(bytes(data[: max(len(data) - cut, 0)] if cut % 3 else data))
    res = invoke("replay", path)
    clean_or_one_line(res)
    if res.exit_code == 0:
        read_trace(path)  # what replay accepted reads back


# -- an edited run; names; numbers; sizes ----------------------------------------------------
def test_an_edited_config_is_refused_naming_the_changed_keys(run):
    before = (run / "qtable.npz").read_bytes()
    cfg = (run / "config.yaml").read_text()
    (run / "config.yaml").write_text(cfg.replace("alpha: 0.1", "alpha: 0.25")
                                     .replace("gamma: 0.9", "gamma: 0.8"))
    line = exit_2_one_line(invoke("resume", run, "-n", "5", "--no-trace"))
    assert "learning.alpha" in line and "learning.gamma" in line
    assert (run / "qtable.npz").read_bytes() == before
    # episodes.count (resume -n adds episodes) and evaluation do not change what resume does
    (run / "config.yaml").write_text(cfg.replace("count: 30", "count: 99")
                                     .replace("starts: 200", "starts: 50"))
    assert invoke("resume", run, "-n", "2", "--no-trace").exit_code == 0


def _drop_from_saved_config(run, key):
    """The Q-table as an earlier forcerl wrote it: its resolved config without ``key``."""
    members = npz_members(run / "qtable.npz")
    saved = json.loads(str(members["resume_config"]))
    del saved[key]
    members["resume_config"] = np.array(json.dumps(saved, sort_keys=True))
    with open(run / "qtable.npz", "wb") as f:
        np.savez(f, **members)


def test_a_run_from_before_a_new_key_resumes_when_the_key_is_at_its_default(run):
    # learning.terminal is at its default in this run: a key the older checkpoint lacks
    _drop_from_saved_config(run, "learning.terminal")
    assert invoke("resume", run, "-n", "2", "--no-trace").exit_code == 0


def test_a_run_from_before_a_new_key_is_refused_when_the_key_is_set(run):
    # learning.replay_sweeps is 1 here, not its default 0: the older run did not train so
    _drop_from_saved_config(run, "learning.replay_sweeps")
    assert "learning.replay_sweeps" in exit_2_one_line(
        invoke("resume", run, "-n", "2", "--no-trace"))


@pytest.mark.parametrize("args,needle", [
    (["validate", "name=../../x"], "plain folder name"),
    (["validate", "name=a\x07b"], "control characters"),
    (["validate", "name=.hidden"], "plain folder name"),
    (["train", "-n", "1", "--runs-dir", "runs\nx"], "control characters"),
    (["evaluate", "--experiment", "thesis", "--starts", "1", "--name", "../../x", "--out", "."],
     "plain folder name"),
    (["evaluate", "--experiment", "thesis", "--duration", "nan"], "finite"),
    (["evaluate", "--experiment", "thesis", "--duration", "inf"], "finite"),
    (["evaluate", "--experiment", "thesis", "--hold-force", "nan"], "finite"),
    (["evaluate", "--experiment", "thesis", "--start", "nan,1"], "finite"),
    (["train", "--checkpoint-seconds", "nan"], "--checkpoint-seconds"),
    (["report", "x", "--hold-force", "inf"], "finite"),
    (["validate", "learning=2"], "learning is a section"),
    (["validate", "thesis", "learning.alpha=2"], "override 'learning.alpha=2'"),
    (["validate", "thesis", "learning.alpha=*x"], "learning.alpha"),
    (["train", "--bogus"], "No such option"),
    (["evaluate", "--starts", "abc"], "--starts"),
    (["nosuch"], "No such command"),
    (["resume"], "Missing argument"),
    (["train", "thesis", "learning.velocity_bins=2000"], "learning.velocity_bins"),
    (["train", "thesis", "--memory-limit", "1M"], "--memory-limit"),
    (["evaluate", "--experiment", "thesis", "--starts", "1000000000000"], "--starts"),
    (["evaluate", "--experiment", "thesis", "--duration", "1e9"], "--duration"),
    (["evaluate", "--experiment", "thesis", "--trace", "all", "--starts", "100000000"],
     "--starts"),
])
def test_bad_command_lines_are_one_line(tmp_path, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("FORCERL_MEMORY_LIMIT", "")  # --memory-limit sets it: undone after
    t0 = time.monotonic()
    line = exit_2_one_line(invoke(*args))
    assert needle in line
    assert time.monotonic() - t0 < 30
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("qtable.npz"))


def test_did_you_mean_never_suggests_what_was_typed():
    line = exit_2_one_line(invoke("validate", "learning=0.1"))
    assert "did you mean 'learning'" not in line
    line = exit_2_one_line(invoke("validate", "learning.aplha=0.2"))
    assert "did you mean 'alpha'" in line


def test_validate_reports_the_memory_estimate():
    res = invoke("validate", "thesis")
    assert res.exit_code == 0 and "memory estimate for training" in res.stdout
    big = invoke("validate", "thesis", "learning.velocity_bins=2000")
    assert "TiB" in big.stdout and big.exit_code == 2


def test_json_never_prints_nan(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = invoke("train", "thesis", "-n", "3", "--seeds", "0", "--no-trace", "--json", "-q")
    assert res.exit_code == 0, res.output
    group = json.loads(res.stdout)["group"]
    ev = invoke("evaluate", group, "--starts", "2", "--json")  # one seed: no t-interval

    def refuse(name):
        raise AssertionError(f"{name} in --json output")

    summary = json.loads(ev.stdout, parse_constant=refuse)
    assert summary["mean_success_ci95"] == [None, None] or all(
        math.isfinite(v) for v in summary["mean_success_ci95"])


# -- a failing sink never costs the checkpoint ------------------------------------------------
class BrokenSink:
    path = Path("broken.mcap")

    def __init__(self):
        self.chunks = 0

    def chunk(self, cfg, chunk, agent):
        self.chunks += 1
        if self.chunks == 2:
            raise OSError(28, "No space left on device", "broken.mcap")

    def close(self, status):
        pass


def test_a_failing_sink_stops_after_saving_the_checkpoint(tmp_path):
    from forcerl_cli import load_experiment

    cfg = load_experiment("thesis", ["episodes.count=200"])
    agent = AgentState.new(cfg)
    storage.write_text_atomic(tmp_path / "config.yaml", cfg.to_yaml())
    with pytest.raises(SinkError, match="No space left on device.*checkpoint was saved"):
        train_new(tmp_path, cfg, 2000, [StepSink(BrokenSink())],
                  learner=TabularLearner(cfg, agent), checkpoint_seconds=1e9)
    _, saved, info = qtable.load_run(tmp_path)
    assert saved.episodes_done == agent.episodes_done > 0  # the chunks trained were saved
    assert "No space left" in info["error"] and info["status"] == "interrupted"
    assert storage.count_episode_rows(tmp_path) == saved.episodes_done


def test_forcerl_errors_are_single_lines(run):
    members = npz_members(run / "qtable.npz")
    members["Q"] = np.full(members["Q"].shape, np.nan)
    write_npz(run / "qtable.npz", members)
    with pytest.raises(ForcerlError) as exc:
        qtable.load_run(run)
    assert "\n" not in str(exc.value) and "non-finite" in str(exc.value)


def test_an_output_path_that_cannot_be_written_names_it_not_its_temporary(tmp_path):
    with pytest.raises(ForcerlError) as exc:
        storage.write_text_atomic(tmp_path / "nodir" / "best.yaml", "x: 1\n")
    assert str(exc.value) == (f"{tmp_path / 'nodir' / 'best.yaml'}: cannot write: no such "
                              f"folder {tmp_path / 'nodir'}")
    (tmp_path / "out").mkdir()
    with pytest.raises(ForcerlError) as exc:
        storage.write_text_atomic(tmp_path / "out", "x: 1\n")
    assert str(exc.value) == f"{tmp_path / 'out'}: cannot write: it is a folder; give a file name"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["out"]  # no temporary left
