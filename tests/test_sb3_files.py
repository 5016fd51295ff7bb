"""An SB3 run folder opens without running code from it: runs of an older forcerl
(``model.zip``, ``replay_buffer.pkl``: pickles) need ``--trust-pickles``, a crafted zip runs
nothing without it, and ``kill -9`` at any moment of a checkpoint leaves a run that resumes."""

import base64
import json
import os
import pickle
import signal
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from clirun import invoke, spawn, wait_for

pytest.importorskip("stable_baselines3")

TINY = ["learning.algorithm=dqn", "sb3.learning_starts=20", "sb3.buffer_size=2000"]
FLAG_LINE = ("an SB3 model written by an older forcerl, in SB3's zip, which holds pickles: "
             "loading it runs code from the file; refused without --trust-pickles")


def train(tmp_path, n=20):
    res = invoke("train", "fast", *TINY, "-n", n, "--eval-every", 10, "--eval-starts", 5,
                 "--json", "--runs-dir", tmp_path / "runs")
    assert res.exit_code == 0, res.output
    return Path(json.loads(res.stdout)["run_dir"])


def as_older_forcerl(run):
    """Rewrite a run folder as forcerl before sb3_checkpoint.npz wrote it: SB3's own
    ``model.save`` and ``save_replay_buffer``, their SHA-256 in run.json."""
    from forcerl_cli.learners import sb3_files
    from forcerl_cli.learners.sb3 import make_env

    cfg, info = sb3_files.load_sb3_run(run)
    model = sb3_files.load_model(run, cfg, info, env=make_env(cfg, 0))
    model.save(run / "model.zip")
    model.save_replay_buffer(run / "replay_buffer.pkl")
    (run / "sb3_checkpoint.npz").unlink()
    saved = json.loads((run / "run.json").read_text())
    saved |= {"model_sha256": sb3_files.sha256(run / "model.zip"),
              "replay_sha256": sb3_files.sha256(run / "replay_buffer.pkl")}
    (run / "run.json").write_text(json.dumps(saved))


def evaluate(run, *flags):
    res = invoke("evaluate", run, "--starts", 5, "--json", *flags)
    return res, json.loads(res.stdout) if res.exit_code == 0 else None


def test_an_older_run_needs_trust_pickles_and_a_resume_converts_it(tmp_path):
    run = train(tmp_path)
    _, before = evaluate(run)
    as_older_forcerl(run)
    for cmd in (["evaluate", run], ["resume", run, "-n", 2], ["robustness", run],
                ["report", run]):
        res = invoke(*cmd)
        assert res.exit_code == 2, res.output
        (line,) = res.output.strip().splitlines()
        assert line.startswith(f"error: {run / 'model.zip'}: {FLAG_LINE}"), line
    from forcerl_cli.errors import CheckpointError
    from forcerl_cli.viz import watch

    with pytest.raises(CheckpointError, match="refused without --trust-pickles"):
        watch.load_greedy(run)
    assert watch.load_greedy(run, trust_pickles=True).with_model().model is not None
    res = invoke("report", run, "--trust-pickles")
    assert res.exit_code == 0, res.output
    res, trusted = evaluate(run, "--trust-pickles")
    assert res.exit_code == 0, res.output
    assert trusted["successes"] == before["successes"]  # the same weights
    res = invoke("resume", run, "-n", 5, "--trust-pickles", "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["episodes_done"] >= 25
    files = {p.name for p in run.iterdir()}
    assert "sb3_checkpoint.npz" in files and not files & {"model.zip", "replay_buffer.pkl"}
    info = json.loads((run / "run.json").read_text())
    assert info["model_sha256"] is None and info["replay_sha256"] is None
    res, _ = evaluate(run)  # converted: no flag needed any more
    assert res.exit_code == 0, res.output


def test_the_same_resume_of_the_same_folder_gives_the_same_run(tmp_path):
    """The checkpoint restores every random stream: two copies of a run folder resumed alike
    train the same episodes and end with the same arrays, bit for bit."""
    import shutil

    run = train(tmp_path, 20)
    copy = run.with_name(run.name + "-copy")
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns(".lock"))
    for d in (run, copy):
        res = invoke("resume", d, "-n", 15, "--eval-every", 0)
        assert res.exit_code == 0, res.output
    assert (run / "episodes.csv").read_text() == (copy / "episodes.csv").read_text()
    with np.load(run / "sb3_checkpoint.npz") as a, np.load(copy / "sb3_checkpoint.npz") as b:
        assert a.files == b.files
        for k in a.files:  # ep_info's last column is SB3's wall clock
            x, y = (a[k][:, :2], b[k][:, :2]) if k == "ep_info" else (a[k], b[k])
            assert np.array_equal(x, y), k


def test_a_resume_continues_the_saved_random_streams(tmp_path):
    """Loaded to train, the agent's generators are the checkpoint's (torch, numpy, the
    action space, each env), not the run seed's fresh ones."""
    import torch

    from forcerl_cli.learners import sb3_files
    from forcerl_cli.learners.sb3 import make_env

    run = train(tmp_path, 20)
    cfg, info = sb3_files.load_sb3_run(run)
    meta = info["checkpoint_meta"]
    model = sb3_files.load_model(run, cfg, info, env=make_env(cfg, cfg.seed))
    with np.load(run / "sb3_checkpoint.npz", allow_pickle=False) as npz:
        assert np.array_equal(torch.get_rng_state().numpy(), npz["rng/torch"])
        assert np.array_equal(np.random.get_state(legacy=False)["state"]["key"],
                              npz["rng/numpy"])
    assert model.action_space.np_random.bit_generator.state == meta["action_space_rng"]
    envs = [g.bit_generator.state for g in model.get_env().get_attr("np_random")]
    assert envs == meta["env_rngs"]
    fresh = make_env(cfg, cfg.seed)
    fresh.reset()  # seeded as a new run's env, one start drawn
    assert envs != [g.bit_generator.state for g in fresh.get_attr("np_random")]
    assert model.num_timesteps == info["env_steps"] and model.replay_buffer.pos > 0


@pytest.mark.parametrize("algo, extra", [
    ("ppo", ["sb3.n_envs=4", "sb3.n_steps=8", "sb3.batch_size=16", "sb3.n_epochs=2"]),
    ("a2c", ["sb3.n_envs=4", "sb3.n_steps=4"])])
def test_on_policy_agents_resume_with_their_optimizer_state(tmp_path, algo, extra):
    """PPO (Adam) and A2C (RMSprop): the optimizer's state is in the checkpoint, loaded back
    as saved, and a resume continues the counters."""
    from forcerl_cli.learners import sb3_files
    from forcerl_cli.learners.sb3 import make_env

    res = invoke("train", "fast", f"learning.algorithm={algo}", *extra, "-n", 20, "--json",
                 "--eval-every", 0, "--runs-dir", tmp_path / "runs")
    assert res.exit_code == 0, res.output
    run = Path(json.loads(res.stdout)["run_dir"])
    cfg, info = sb3_files.load_sb3_run(run)
    model = sb3_files.load_model(run, cfg, info, env=make_env(cfg, cfg.seed))
    state = model.policy.optimizer.state_dict()["state"]
    with np.load(run / "sb3_checkpoint.npz", allow_pickle=False) as npz:
        saved = [k for k in npz.files if k.startswith("optimizer/")]
        assert saved and len(saved) == sum(len(v) for v in state.values())
        for k in saved:
            _, i, key = k.split("/")
            assert np.array_equal(state[int(i)][key].numpy(), npz[k]), k
    assert model._n_updates == info["checkpoint_meta"]["n_updates"] > 0
    res = invoke("resume", run, "-n", 10, "--json", "--eval-every", 0)
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["episodes_done"] >= 30 and out["env_steps"] > info["env_steps"]


class _WritesMarker:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('code from the file ran')",))


def test_a_crafted_model_zip_runs_no_code_without_the_flag(tmp_path):
    """A model.zip whose pickle writes a file when unpickled (and the run.json hash the
    crafter rewrote): refused, nothing run; with the flag, the code does run."""
    run = train(tmp_path, 10)
    as_older_forcerl(run)
    marker = tmp_path / "marker"
    zpath = run / "model.zip"
    with zipfile.ZipFile(zpath) as z:
        members = {n: z.read(n) for n in z.namelist()}
    data = json.loads(members["data"])
    payload = base64.b64encode(pickle.dumps(_WritesMarker(marker))).decode()
    data["lr_schedule"] = {":type:": "<class 'function'>", ":serialized:": payload}
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(zpath, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    from forcerl_cli.learners.sb3_files import sha256

    info = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps(info | {"model_sha256": sha256(zpath)}))
    for cmd in (["evaluate", run], ["resume", run, "-n", 2], ["robustness", run],
                ["report", run]):
        res = invoke(*cmd)
        assert res.exit_code == 2 and FLAG_LINE in res.output, res.output
        assert not marker.exists()
    invoke("evaluate", run, "--starts", 2, "--trust-pickles")
    assert marker.read_text() == "code from the file ran"  # the file was a real exploit


def test_a_run_json_one_checkpoint_behind_is_continued_not_refused(tmp_path):
    """A kill between the checkpoint's rename and run.json's leaves run.json one checkpoint
    behind: the checkpoint holds its own count, so the run continues from it (and run.json
    is rewritten); a run.json ahead of its checkpoint is never written by forcerl: refused."""
    run = train(tmp_path, 10)
    older = (run / "run.json").read_text()
    res = invoke("resume", run, "-n", 10, "--json", "--eval-every", 0)
    assert res.exit_code == 0, res.output
    done = json.loads(res.stdout)["episodes_done"]
    (run / "run.json").write_text(older)  # as if killed before run.json's rename
    res, ev = evaluate(run)
    assert res.exit_code == 0, res.output
    assert ev["episodes_done"] == done
    res = invoke("resume", run, "-n", 5, "--json", "--eval-every", 0)
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["episodes_done"] >= done + 5
    assert json.loads((run / "run.json").read_text())["episodes_done"] >= done + 5
    ahead = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps(ahead | {"episodes_done": 10**15}))
    res = invoke("resume", run, "-n", 5)
    assert res.exit_code == 2 and "ahead of its checkpoint's" in res.output, res.output


@pytest.mark.slow
def test_kill_9_during_checkpoints_always_leaves_a_resumable_run(tmp_path):
    """A resume that checkpoints after every env step (--checkpoint-seconds 0) killed with
    SIGKILL at random moments (a seeded generator), again and again: each time the next
    resume opens the folder and continues, never refused."""
    run = train(tmp_path, 10)
    rng = np.random.default_rng(19)
    ckpt = run / "sb3_checkpoint.npz"
    done = []
    for _ in range(4):
        seen = ckpt.stat().st_mtime_ns
        proc = spawn("resume", run, "-n", 100_000, "--checkpoint-seconds", 0, "-q",
                     cwd=tmp_path)
        wait_for(lambda s=seen: ckpt.stat().st_mtime_ns != s, proc, timeout=120)
        # checkpointing now (a new one every env step): kill it anywhere within
        time.sleep(float(rng.uniform(0.0, 0.6)))
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate()
        res = invoke("resume", run, "-n", 1, "--json", "--checkpoint-seconds", 0)
        assert res.exit_code == 0, res.output
        summary = json.loads(res.stdout)
        info = json.loads((run / "run.json").read_text())
        assert info["episodes_done"] == summary["episodes_done"]
        rows = np.loadtxt(run / "episodes.csv", delimiter=",", skiprows=1, ndmin=2)
        assert list(rows[:, 0]) == list(range(1, summary["episodes_done"] + 1))
        done.append(summary["episodes_done"])
    assert done == sorted(done) and done[-1] > 11  # every kill kept trained episodes
