"""SAC and TD3 (continuous actions): their checkpoint round trip on Gymnasium's Pendulum-v1
(weights, the actor's, critic's and entropy coefficient's optimizers, the Box replay
buffer, counters and random streams: the next actions and the next update are the same),
a damaged member as one line, and the sb3 section's checks of their keys and actions."""

import numpy as np
import pytest

from forcerl_cli.errors import CheckpointError, ConfigError

pytest.importorskip("stable_baselines3")

KWARGS = {"learning_starts": 20, "buffer_size": 500, "batch_size": 16,
          "policy_kwargs": {"net_arch": [16, 16]}}


def agent(algo, steps):
    import gymnasium as gym
    import stable_baselines3
    import torch
    from stable_baselines3.common.logger import Logger

    torch.set_num_threads(1)
    model = getattr(stable_baselines3, algo.upper())(
        "MlpPolicy", gym.make("Pendulum-v1"), seed=3, device="cpu",
        **KWARGS | {"policy_kwargs": dict(KWARGS["policy_kwargs"])})  # SB3 adds to it
    model.set_logger(Logger(None, []))  # train() records its losses
    if steps:
        model.learn(steps)
    return model


def saved(tmp_path, model, **replace):
    from forcerl_cli.learners.sb3_checkpoint import model_arrays

    arrays, meta = model_arrays(model)
    arrays |= replace
    path = tmp_path / "ckpt.npz"
    np.savez(path, **arrays)
    return path, meta


def tensors(model):
    out = {f"policy/{k}": v.numpy().copy() for k, v in model.policy.state_dict().items()}
    for name in ("actor", "critic"):
        for i, st in getattr(model, name).optimizer.state_dict()["state"].items():
            out |= {f"{name}/{i}/{k}": v.numpy().copy() for k, v in st.items()}
    if getattr(model, "log_ent_coef", None) is not None:
        out["log_ent_coef"] = model.log_ent_coef.detach().numpy().copy()
        for i, st in model.ent_coef_optimizer.state_dict()["state"].items():
            out |= {f"ent/{i}/{k}": v.numpy().copy() for k, v in st.items()}
    return out


def next_steps(model):
    """The next exploring action, warm-up action and two updates (torch's, numpy's and the
    action space's random streams), and the agent after them."""
    obs = np.array([[0.3, -0.2, 0.1]], dtype=np.float32)
    act = model.predict(obs, deterministic=False)[0], model.action_space.sample()
    model.train(gradient_steps=2, batch_size=16)
    return act, tensors(model)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_save_load_gives_the_same_agent_and_its_next_steps(tmp_path, algo):
    from forcerl_cli.learners.sb3_checkpoint import load_into

    model = agent(algo, 60)
    path, meta = saved(tmp_path, model)
    before = tensors(model)
    rows = model.replay_buffer.pos
    buffer = {f: getattr(model.replay_buffer, f)[:rows].copy()
              for f in ("observations", "next_observations", "actions", "rewards", "dones")}
    counters = (model.num_timesteps, model._n_updates)
    act, after = next_steps(model)  # the global generators are shared: one agent at a time
    fresh = agent(algo, 0)
    load_into(path, fresh, meta, training=True)
    loaded = tensors(fresh)
    assert before.keys() == loaded.keys() and len(before) > 20
    assert all(np.array_equal(before[k], loaded[k]) for k in before)
    assert rows == 60 and fresh.replay_buffer.pos == rows and not fresh.replay_buffer.full
    assert all(np.array_equal(v, getattr(fresh.replay_buffer, f)[:rows])
               for f, v in buffer.items())
    assert fresh.replay_buffer.actions.dtype == np.float32
    assert (fresh.num_timesteps, fresh._n_updates) == counters
    act2, after2 = next_steps(fresh)
    assert all(np.array_equal(x, y) for x, y in zip(act, act2, strict=True))
    assert all(np.array_equal(after[k], after2[k]) for k in after)
    assert not all(np.array_equal(after[k], before[k]) for k in after)  # they did train


def test_a_damaged_member_is_one_line(tmp_path):
    from forcerl_cli.learners.sb3_checkpoint import load_into, model_arrays

    model = agent("sac", 40)
    arrays, _ = model_arrays(model)
    acts = arrays["buffer/actions"].copy()
    acts[3] = 1.5
    crit = next(k for k in arrays if k.startswith("optimizer_critic/"))
    cases = {
        "buffer/actions outside [-1, 1]": {"buffer/actions": acts},
        "extra/log_ent_coef holds a NaN": {"extra/log_ent_coef":
                                           np.array([np.nan], np.float32)},
        f"{crit} has shape": {crit: np.zeros((2, 2), arrays[crit].dtype)},
        "optimizer_actor/99/exp_avg is not a part of the optimizers":
            {"optimizer_actor/99/exp_avg": np.zeros(1, np.float32)},
        "extra/log_alpha is not a part": {"extra/log_alpha": np.zeros(1, np.float32)},
    }
    for needle, replace in cases.items():
        path, meta = saved(tmp_path, model, **replace)
        with pytest.raises(CheckpointError) as exc:
            load_into(path, agent("sac", 0), meta, training=True)
        assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)


def test_sac_keys_and_actions_are_checked():
    from forcerl_cli import sb3_params

    out = sb3_params.resolve("sac", {"ent_coef": "1e-3", "target_entropy": "auto"},
                             spatial=True, actions="continuous")
    assert out["ent_coef"] == 0.001 and out["target_entropy"] == "auto"
    td3 = sb3_params.resolve("td3", {}, spatial=True, actions="continuous")
    # SB3's own defaults, written out (what config.yaml records)
    assert (out["learning_rate"], td3["learning_rate"], td3["policy_delay"]) == (3e-4, 1e-3, 2)
    assert out["buffer_size"] == td3["buffer_size"] == 1_000_000 and "verbose" not in td3
    noise = sb3_params.constructor_kwargs(sb3_params.resolve(
        "td3", {"action_noise": 0.2}, spatial=True, actions="continuous"))["action_noise"]
    assert np.array_equal(noise._sigma, [0.2, 0.2, 0.2])  # Gaussian, on each component
    bad = [("sac", {"ent_coef": "autox"}, "sb3.ent_coef = 'autox': must be a number >= 0, "
            "auto or auto_<start>"),
           ("td3", {"policy_delay": 0}, "sb3.policy_delay = 0: must be >= 1"),
           ("td3", {"action_noise": -0.1}, "sb3.action_noise = -0.1: must be >= 0"),
           ("sac", {"n_step": 3}, "unknown key sb3.n_step for sac; did you mean 'n_steps'?")]
    for algo, given, needle in bad:
        with pytest.raises(ConfigError) as exc:
            sb3_params.resolve(algo, given, spatial=True, actions="continuous")
        assert needle in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        sb3_params.resolve("sac", {}, spatial=True, actions="discrete")
    assert exc.value.problems == [
        "<config>: learning.algorithm = 'sac': SAC needs continuous actions (control.actions: "
        "continuous); this experiment's control.actions is discrete: choose one of "
        "q_learning, dqn, ppo, a2c"]
    with pytest.raises(ConfigError) as exc:
        sb3_params.resolve("dqn", {}, spatial=True, actions="continuous")
    assert "DQN needs discrete actions" in str(exc.value)
    assert "choose one of ppo, a2c, sac, td3" in str(exc.value)


def test_a_planar_experiment_refuses_sac_in_one_line():
    from clirun import invoke

    res = invoke("validate", "fast", "learning.algorithm=td3")
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1
    assert ("learning.algorithm = 'td3': TD3 needs continuous actions (control.actions: "
            "continuous, an experiment in space); a planar experiment's actions are "
            "discrete: choose one of q_learning, dqn, ppo, a2c") in res.output


# -- on the spatial env, through the CLI ----------------------------------------------------
SPATIAL = ["control.actions=continuous", "episodes.steps=20", "episodes.count=40",
           "sb3.learning_starts=40", "sb3.batch_size=32", "sb3.buffer_size=5000",
           "sb3.policy_kwargs={net_arch: [32, 32]}"]
"""a tiny budget that still updates the networks: 20-step episodes, updates from step 40"""


def train_spatial(tmp_path, algo, n, *extra):
    from clirun import invoke

    res = invoke("train", "panda", f"learning.algorithm={algo}", *SPATIAL, *extra, "-n", n,
                 "--eval-every", 5, "--eval-starts", 3, "--json", "--runs-dir",
                 tmp_path / "runs")
    assert res.exit_code == 0, res.output
    import json

    return json.loads(res.stdout)


def spatial_arrays(run):
    with np.load(run / "sb3_checkpoint.npz", allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files if k not in ("meta", "ep_info")}  # wall times


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_spatial_training_is_deterministic_resumes_and_evaluates(tmp_path, algo):
    import json
    from pathlib import Path

    from clirun import invoke

    from forcerl_cli.runs.evaluations import read_evaluations

    a, b = (Path(train_spatial(tmp_path, algo, 10, "seed=2")["run_dir"]) for _ in range(2))
    xa, xb = spatial_arrays(a), spatial_arrays(b)
    assert xa.keys() == xb.keys() and all(np.array_equal(xa[k], xb[k]) for k in xa)
    assert {f"buffer/{f}" for f in ("observations", "actions")} <= xa.keys()
    assert xa["buffer/actions"].dtype == np.float32 and xa["buffer/actions"].shape[1:] == (1, 3)
    assert any(k.startswith("optimizer_critic/") for k in xa)  # it did update
    assert ("extra/log_ent_coef" in xa) == (algo == "sac")
    first = json.loads((a / "run.json").read_text())
    res = invoke("resume", a, "-n", 5, "--eval-every", 5, "--eval-starts", 3, "--json")
    assert res.exit_code == 0, res.output
    r = json.loads(res.stdout)
    assert r["episodes_done"] == 15 and r["env_steps"] > first["env_steps"]
    assert list(read_evaluations(a)["episode"])[-1] >= 15
    res = invoke("evaluate", a, "--starts", 3, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["n_starts"] == 3


def test_a_ranged_perturbation_is_refused_for_an_sb3_agent_in_space():
    """A rule of the config, so it is refused before any run folder is made."""
    import dataclasses

    from forcerl_cli import load_experiment
    from forcerl_cli.config import Factor

    cfg = load_experiment("panda", ["learning.algorithm=sac", "control.actions=continuous"])
    with pytest.raises(ConfigError) as exc:
        dataclasses.replace(cfg, perturbation=dataclasses.replace(
            cfg.perturbation, friction_scale=Factor((0.5, 1.5))))
    assert exc.value.problems == [
        "perturbation.friction_scale = [0.5, 1.5]: an SB3 agent on a spatial experiment "
        "trains on fixed values (give one value; a range per episode: the q_learning table)"]
