"""Stable-Baselines3 learners through the CLI: training and evaluating each algorithm on a
tiny budget, the model file round trip, resume continuing the counters, determinism, the
sb3 section's checks and the one-line error without SB3 installed (simulated)."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from clirun import invoke

from forcerl_cli import load_experiment
from forcerl_cli.errors import ConfigError
from forcerl_cli.runs.evaluations import read_evaluations

pytest.importorskip("stable_baselines3")  # the [sb3] extra; CI installs it

# tiny budgets that still update the networks: DQN learns from step 20, PPO/A2C roll out
# 4 envs x 8 steps
TINY = {"dqn": ["sb3.learning_starts=20", "sb3.buffer_size=2000"],
        "ppo": ["sb3.n_envs=4", "sb3.n_steps=8", "sb3.batch_size=16", "sb3.n_epochs=2"],
        "a2c": ["sb3.n_envs=4", "sb3.n_steps=4"]}



def load(run, training=False):
    """The agent of an SB3 run folder as evaluate (policy) or resume (everything) loads it."""
    from forcerl_cli.learners import sb3_files
    from forcerl_cli.learners.sb3 import make_env

    cfg, info = sb3_files.load_sb3_run(run)
    return sb3_files.load_model(run, cfg, info, env=make_env(cfg, 0) if training else None)


def train(tmp_path, algo, n=30, *extra):
    res = invoke("train", "fast", f"learning.algorithm={algo}", *TINY[algo], *extra, "-n", n,
                 "--eval-every", 10, "--eval-starts", 5, "--json", "--runs-dir",
                 tmp_path / "runs")
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


@pytest.mark.parametrize("algo", ["dqn", "ppo", "a2c"])
def test_train_and_evaluate_each_algorithm(tmp_path, algo):
    s = train(tmp_path, algo)
    run = Path(s["run_dir"])
    assert s["algorithm"] == algo and s["episodes_done"] >= 30 and s["env_steps"] >= 30
    files = {p.name for p in run.iterdir()}
    assert {"config.yaml", "run.json", "sb3_checkpoint.npz", "episodes.csv",
            "evaluations.csv"} <= files
    assert not files & {"model.zip", "replay_buffer.pkl"}  # no pickle
    with np.load(run / "sb3_checkpoint.npz", allow_pickle=False) as npz:
        assert ("buffer/observations" in npz.files) == (algo == "dqn")
    info = json.loads((run / "run.json").read_text())
    assert info["algorithm"] == algo and info["env_steps"] == s["env_steps"]
    ev = read_evaluations(run)
    # every 10 episodes; with n_envs copies several episodes can end in one step
    late = ev["episode"] - [10, 20, 30]
    assert len(late) == 3 and np.all((late >= 0) & (late < len(TINY[algo]) + 4))
    # model round trip: evaluate loads the checkpoint and gives the last in-training
    # evaluation
    res = invoke("evaluate", run, "--starts", 5, "--json")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["successes"] == int(ev["successes"][-1])
    assert summary["n_starts"] == 5 and summary["episodes_done"] == s["episodes_done"]
    res = invoke("report", run)
    assert res.exit_code == 0, res.output
    assert (run / "figures" / "eval_curve.png").exists()
    res = invoke("report", run, "--hold-force", 5)  # refused, not silently dropped
    assert res.exit_code == 2 and res.output.strip().splitlines() == [
        f"error: --hold-force 5: {run} is an SB3 run, whose test keeps no trace to draw the "
        "force after the hand-over from; drop --hold-force"]


def test_continuous_observation(tmp_path):
    s = train(tmp_path, "dqn", 20, "learning.observation=continuous")
    cfg = load_experiment(Path(s["run_dir"]) / "config.yaml")
    assert cfg.learning.observation == "continuous"
    model = load(Path(s["run_dir"]))
    assert model.observation_space.shape == (13,)


def test_same_seed_same_result(tmp_path):
    a, b = (Path(train(tmp_path, "dqn", 25, "seed=4")["run_dir"]) for _ in range(2))
    assert (a / "episodes.csv").read_text() == (b / "episodes.csv").read_text()
    ea, eb = read_evaluations(a), read_evaluations(b)
    assert np.array_equal(ea["successes"], eb["successes"])
    ma, mb = (load(d) for d in (a, b))
    for (ka, va), (_, vb) in zip(ma.policy.state_dict().items(),
                                 mb.policy.state_dict().items(), strict=True):
        assert np.array_equal(va.numpy(), vb.numpy()), ka
    c = Path(train(tmp_path, "dqn", 25, "seed=5")["run_dir"])
    assert (a / "episodes.csv").read_text() != (c / "episodes.csv").read_text()


def test_resume_continues_counters_schedule_and_buffer(tmp_path):
    # the schedule spans episodes.count x 6 steps = 300 env steps from 1 down to 0.05
    s = train(tmp_path, "dqn", 30, "episodes.count=50", "sb3.exploration_fraction=1.0")
    run = Path(s["run_dir"])
    res = invoke("resume", run, "-n", 20, "--eval-every", 10, "--eval-starts", 5, "--json")
    assert res.exit_code == 0, res.output
    r = json.loads(res.stdout)
    assert r["episodes_done"] == 50 and r["env_steps"] > s["env_steps"]
    rows = np.loadtxt(run / "episodes.csv", delimiter=",", skiprows=1)
    assert list(rows[:, 0]) == list(range(1, 51))
    eps = rows[:, 4]
    assert np.all(np.diff(eps) <= 1e-12) and np.all(np.diff(eps) > -0.05)  # no restart
    # one linear schedule across the resume: the rate of the episode's last step is the
    # schedule at the env steps before it
    before = np.cumsum(rows[:, 5]) - 1
    assert np.allclose(eps, np.maximum(0.05, 1 - 0.95 * before / 300))
    info = json.loads((run / "run.json").read_text())
    model = load(run, training=True)
    assert model.num_timesteps == r["env_steps"] == info["env_steps"]
    # kept across the resume; SB3 stops each learn() call (train, resume) before storing
    # the transition of its last step
    assert model.replay_buffer.size() == r["env_steps"] - 2
    assert list(read_evaluations(run)["episode"]) == [10, 20, 30, 40, 50]


def test_a_damaged_checkpoint_or_edited_config_is_refused(tmp_path):
    """What is read back is checked against the agent config.yaml builds: a NaN weight, an
    array of the wrong shape, an edited hyperparameter: one line, exit 2, for evaluate and
    resume alike."""
    run = Path(train(tmp_path, "dqn", 10)["run_dir"])
    ckpt = run / "sb3_checkpoint.npz"
    good = ckpt.read_bytes()

    def rewrite(change):
        with np.load(ckpt, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        change(arrays)
        np.savez(ckpt, **arrays)

    def refused(needle):
        for cmd in (["evaluate", run, "--starts", 3], ["resume", run, "-n", 5]):
            res = invoke(*cmd)
            assert res.exit_code == 2, res.output
            lines = res.output.strip().splitlines()
            assert len(lines) == 1 and needle in lines[0], lines
        ckpt.write_bytes(good)

    key = "policy/q_net.q_net.0.weight"

    def nan(a):
        a[key] = a[key].copy()
        a[key][0, 0] = np.nan

    rewrite(nan)
    refused(f"{ckpt}: {key} holds a NaN or an infinity")
    rewrite(lambda a: a.update({key: a[key][:, :3]}))
    refused(f"{ckpt}: {key} has shape")
    rewrite(lambda a: a.update({"buffer/actions": np.full_like(a["buffer/actions"], 99)}))
    res = invoke("resume", run, "-n", 5)  # evaluate reads the policy alone, resume all
    assert res.exit_code == 2 and res.output.strip().splitlines() == [
        f"error: {ckpt}: buffer/actions outside [0, 37)"]
    ckpt.write_bytes(good)
    cfg = run / "config.yaml"
    cfg.write_text(cfg.read_text().replace("learning_rate: 0.001", "learning_rate: 0.002"))
    refused("edited since the checkpoint was written (changed: sb3.learning_rate)")


@pytest.mark.parametrize("override,needle", [
    ("sb3.batch_sise=8", "unknown key sb3.batch_sise for dqn; did you mean 'batch_size'?"),
    ("sb3.batch_size=eight", "sb3.batch_size = 'eight': must be an integer"),
    ("sb3.train_freq=[4, 2]", "must be an integer or a list [an integer, a string]"),
    ("sb3.seed=1", "sb3.seed = 1: set by forcerl, not by the experiment"),
    ("sb3.policy_kwargs={net_arch: 64}", "net_arch must be a list of layer widths"),
    ("sb3.gamma=1.5", "sb3.gamma = 1.5: must be in [0, 1]"),
    ("sb3.learning_rate=0", "sb3.learning_rate = 0: must be > 0"),
    ("sb3.gradient_steps=0", "sb3.gradient_steps = 0: must be >= 1 or -1 (as many as steps)"),
    ("sb3.verbose=3", "sb3.verbose = 3: must be 0 (silent), 1 (SB3's training table) or 2"),
    ("sb3.tensorboard=2", "sb3.tensorboard = 2: must be true or false"),
    ("sb3.tensorboard_log=tb", "sb3.tensorboard_log = 'tb': set by forcerl: sb3.tensorboard: "
                               "true logs into the run folder's tensorboard/"),
])
def test_bad_hyperparameters_are_one_line(tmp_path, override, needle):
    res = invoke("train", "fast", "learning.algorithm=dqn", override, "--runs-dir",
                 tmp_path / "runs")
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], lines
    assert lines[0].startswith(f"error: override {override!r}: "), lines  # not the preset
    assert not (tmp_path / "runs").exists()


def test_numbers_written_without_a_dot_are_numbers():
    """YAML 1.1 reads 3e-4 and 1e4 as text; an SB3 hyperparameter takes them as numbers,
    as the config's own fields do."""
    cfg = load_experiment("fast", ["learning.algorithm=dqn", "sb3.learning_rate=3e-4",
                                   "sb3.buffer_size=1e4", "sb3.gamma=9e-1"])
    assert cfg.sb3["learning_rate"] == 0.0003 and cfg.sb3["gamma"] == 0.9
    assert cfg.sb3["buffer_size"] == 10_000 and isinstance(cfg.sb3["buffer_size"], int)
    with pytest.raises(ConfigError, match=r"sb3.buffer_size = 0.00015: must be an integer"):
        load_experiment("fast", ["learning.algorithm=dqn", "sb3.buffer_size=1.5e-4"])


def test_sb3_keys_need_an_sb3_algorithm():
    with pytest.raises(ConfigError, match="learning.algorithm is 'q_learning'"):
        load_experiment("fast", ["sb3.gamma=0.9"])


def test_defaults_fill_the_section_and_round_trip(tmp_path):
    cfg = load_experiment("fast", ["learning.algorithm=ppo", "sb3.n_steps=16"])
    assert cfg.sb3["n_steps"] == 16 and cfg.sb3["n_envs"] == 8
    again = load_experiment(cfg.to_mapping())
    assert again.sb3 == cfg.sb3


def test_without_sb3_installed_one_line(tmp_path, monkeypatch):
    """Simulated: importing stable_baselines3 fails (sys.modules entry None)."""
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    res = invoke("train", "fast", "learning.algorithm=ppo", "--runs-dir", tmp_path / "runs")
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert lines[0].endswith(
        "learning.algorithm = 'ppo' needs Stable-Baselines3, which is not installed: "
        "pip install -e '.[sb3]' (Stable-Baselines3 and a CPU torch: pip install "
        "'stable-baselines3>=2.9,<2.10' torch==2.13.0)")
    # the table learner does not need it
    res = invoke("train", "fast", "-n", 5, "--runs-dir", tmp_path / "runs", "--json")
    assert res.exit_code == 0, res.output


def test_batched_probe_equals_evaluate_policy(tmp_path):
    """The in-training evaluation (all starts in one predict per step, stopping at success)
    counts the successes evaluate_policy counts, start by start."""
    from forcerl_cli.evaluation.any_policy import evaluate_policy
    from forcerl_cli.evaluation.during_training import ModelProbe
    for obs in ("discrete", "continuous"):
        run = Path(train(tmp_path, "dqn", 40, f"learning.observation={obs}")["run_dir"])
        cfg = load_experiment(run / "config.yaml")
        model = load(run)
        probe = ModelProbe(cfg, 30)
        res = evaluate_policy(cfg, model, observation=obs, starts=probe.starts)
        assert probe.successes(model) == res.successes


def test_study_of_an_sb3_learner(tmp_path, monkeypatch):
    """forcerl study trains and evaluates SB3 cells like tables: the row has the learning
    speed, the curves figure is drawn."""
    monkeypatch.chdir(tmp_path)
    entry = "fast:learning.algorithm=dqn," + ",".join(TINY["dqn"])
    res = invoke("study", entry, "--seeds", "0-1", "-n", 20, "--starts", 5, "--eval-every", 10,
                 "--jobs", 1, "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    (row,) = out["rows"]
    assert row["status"] == "completed" and row["algorithm"] == "dqn"
    assert row["n_starts"] == 5 and len(row["success_per_seed"]) == 2
    assert len(row["curve"]["episode"]) == 2 and row["episodes_to_50"]["reached"] <= 2
    assert (tmp_path / out["study"] / "success_curves.png").exists()


def test_progress_on_stderr_like_the_table(tmp_path):
    """SB3 training reports progress as the table does: plain lines on stderr (not a
    terminal), nothing with --quiet; stdout holds the summary only."""
    args = ["train", "fast", "learning.algorithm=dqn", *TINY["dqn"], "-n", 20,
            "--runs-dir", tmp_path / "runs"]
    res = invoke(*args)
    assert res.exit_code == 0, res.output
    assert "training: 10/20 episodes" in res.stderr and "training: 20/20 episodes" in res.stderr
    assert res.stdout.startswith("completed: 20 episodes")  # the summary alone
    res = invoke(*args, "--quiet")
    assert res.exit_code == 0, res.output
    assert "training:" not in res.stderr


@pytest.mark.parametrize("algo", ["q_learning", pytest.param("dqn", marks=pytest.mark.slow)])
def test_progress_bar_on_a_terminal_draws_on_stderr(tmp_path, algo):
    """With stderr on a terminal and stdout redirected (``forcerl train ... > log``), the
    bar is drawn on the terminal and the log holds the summary alone."""
    import os
    import pty
    import subprocess

    from clirun import ENV

    master, slave = pty.openpty()
    out = tmp_path / "stdout.txt"
    with out.open("w") as f:
        proc = subprocess.Popen([sys.executable, "-m", "forcerl_cli", "train", "fast",
                                 f"learning.algorithm={algo}", "-n", "20", "--runs-dir",
                                 str(tmp_path / "runs")], stdout=f, stderr=slave,
                                stdin=subprocess.DEVNULL, env=ENV)
        os.close(slave)
        tty = b""
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:  # the child closed the terminal
                break
            if not chunk:
                break
            tty += chunk
        assert proc.wait(timeout=180) == 0, tty.decode(errors="replace")
    os.close(master)
    assert "20/20" in tty.decode(errors="replace") and "\u2501" in tty.decode(errors="replace")
    log = out.read_text()
    assert log.startswith("completed: 20 episodes") and "\u2501" not in log and "\x1b" not in log


def test_verbose_table_goes_to_stderr_and_json_stays_clean(tmp_path):
    """sb3.verbose=1 prints SB3's logger table (with forcerl's keys) on stderr."""
    res = invoke("train", "fast", "learning.algorithm=dqn", *TINY["dqn"], "sb3.verbose=1",
                 "-n", 20, "--eval-every", 10, "--eval-starts", 5, "--json", "--runs-dir",
                 tmp_path / "runs")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)  # nothing else on stdout
    assert summary["status"] == "completed"
    for key in ("ep_rew_mean", "exploration_rate", "filtered_reward", "total_timesteps",
                "eval/", "success_rate"):
        assert key in res.stderr, key
    assert "Using cpu device" in res.stderr
    quiet = invoke("train", "fast", "learning.algorithm=dqn", *TINY["dqn"], "-n", 20,
                   "--json", "--runs-dir", tmp_path / "runs")
    assert quiet.exit_code == 0 and quiet.stderr == ""  # verbose 0: SB3 says nothing


def test_tensorboard_log_in_the_run_folder_continued_by_resume(tmp_path):
    """sb3.tensorboard=true: one TensorBoard run in RUN/tensorboard/, which resume extends on
    the same env-step axis; its eval/success_rate is evaluations.csv."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    s = train(tmp_path, "dqn", 20, "sb3.tensorboard=true")
    run = Path(s["run_dir"])
    res = invoke("resume", run, "-n", 10, "--eval-every", 10, "--eval-starts", 5, "--json")
    assert res.exit_code == 0, res.output
    json.loads(res.stdout)
    (log,) = (run / "tensorboard").iterdir()
    assert log.name == "DQN_1" and len(list(log.glob("events.out.tfevents.*"))) == 2
    acc = EventAccumulator(str(log))
    acc.Reload()
    scalars = acc.Tags()["scalars"]
    assert {"rollout/ep_rew_mean", "rollout/filtered_reward", "eval/success_rate"} <= set(
        scalars)
    ev = read_evaluations(run)
    got = acc.Scalars("eval/success_rate")
    assert [e.step for e in got] == list(ev["env_steps"])  # 10, 20 (train), 30 (resume)
    assert np.allclose([e.value for e in got], ev["success_rate"])
    steps = [e.step for e in acc.Scalars("rollout/ep_rew_mean")]
    assert steps == sorted(steps) and steps[-1] > s["env_steps"]  # continued, not restarted


def test_tensorboard_without_the_package_one_line(tmp_path, monkeypatch):
    """Simulated: importing tensorboard fails (sys.modules entry None)."""
    monkeypatch.setitem(sys.modules, "tensorboard", None)
    res = invoke("train", "fast", "learning.algorithm=dqn", "sb3.tensorboard=true",
                 "--runs-dir", tmp_path / "runs")
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].endswith(
        "sb3.tensorboard = True: needs TensorBoard, which is not installed: "
        "pip install -e '.[sb3]' (or pip install 'tensorboard>=2.22,<3')"), lines
    assert not (tmp_path / "runs").exists()
