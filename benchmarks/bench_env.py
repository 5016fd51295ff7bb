"""Environment speed: env-steps per second of WallPushEnv and WallPushVectorEnv beside
Gymnasium's own Acrobot-v1, all measured in the same run.

    python benchmarks/bench_env.py [--seconds 1] [--repeats 5] [--contention]
                                   [--experiment thesis]

One step of ours is one learning step (``thesis``: 0.1 s = 100 substeps of 1 ms); one
Acrobot-v1 step is one 0.2 s RK4 step of its own.  Every figure is sustained
(``sustained.py``): the median of ``--repeats`` windows of ``--seconds`` each, the contenders
in turn, with the 1-minute load average over its windows beside it; the ratios are medians of
the per-repeat ratios, with the worst repeat.  ``--contention`` runs it all while a busy
process holds one CPU.  Prints:

- the physics alone: ``kernels.env_step_many`` over 256 copies in one compiled call, per
  env-step (no Python in the loop);
- the single env, unwrapped and through ``gymnasium.make`` (its checker and order wrappers),
  and its Python overhead per step beyond the physics [us] (target <= 5 us unwrapped),
  measured on steps of one substep (``simulation.step_duration = dt``), where the physics is
  a small, separately timed part, so that the noise of the physics does not swamp it;
- the vector env with 64 copies (``make_vec(..., vectorization_mode="vector_entry_point")``):
  as made (``threads=None``: it measures and chooses), serial (``threads=1``) and threaded
  (all of numba's threads);
- Acrobot-v1 single (``gymnasium.make``) and ``make_vec(..., vectorization_mode="sync")`` x64,
  random actions: the anchor;
- the ratio of our vector env to Acrobot's sync vector env (targets: >= 10x on an idle
  machine, >= 7x with ``--contention``).
"""

from __future__ import annotations

import argparse
import os

import gymnasium as gym
import numpy as np
import sustained

import forcerl_cli  # noqa: F401  (registers forcerl/WallPush-v0)
from forcerl_cli.envs import ENV_ID, WallPushEnv
from forcerl_cli.sim import kernels
from forcerl_cli.sim import layouts as lay

N_VEC = 64


def single(env, actions: np.ndarray):
    env.reset(seed=0)

    def run(n: int) -> int:
        for i in range(n):
            _, _, terminated, truncated, _ = env.step(actions[i % len(actions)])
            if terminated or truncated:
                env.reset()
        return n
    return run


def vector(env, actions: np.ndarray):
    env.reset(seed=0)  # then next-step autoreset, as in training

    def run(n: int) -> int:
        for i in range(n):
            env.step(actions[i % len(actions)])
        return n * env.num_envs
    return run


def physics(cfg, n_copies: int = 256):
    """``kernels.env_step_many`` over ``n_copies`` random starts, random actions, episodes of
    ``episodes.steps`` steps (fresh starts each episode, as the envs reset)."""
    p = kernels.pack(cfg)
    P = np.tile(p, (n_copies, 1))
    rng = np.random.Generator(np.random.PCG64(0))
    st0 = np.zeros((n_copies, lay.N_STATE))
    for i in range(n_copies):
        kernels.sample_start(p, rng, st0[i])
    horizon = cfg.episodes.steps
    acts = rng.integers(0, cfg.control.n_actions, (horizon, n_copies))
    mask = np.ones(n_copies, np.bool_)
    ev, obs = np.zeros((n_copies, lay.N_EV)), np.zeros((n_copies, lay.N_OBS))
    nsub = cfg.simulation.substeps_per_step
    state = {"st": st0.copy(), "t": 0}

    def run(n: int) -> int:
        rounds = max(1, n // n_copies)
        for _ in range(rounds):
            if state["t"] == horizon:
                state["st"][:], state["t"] = st0, 0
            kernels.env_step_many(P, state["st"], acts[state["t"]], mask, nsub, ev, obs)
            state["t"] += 1
        return rounds * n_copies
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sustained.add_arguments(ap)
    ap.add_argument("--experiment", default="thesis")
    args = ap.parse_args()
    sustained.check_arguments(ap, args)
    with sustained.Contention(args.contention) as contention:
        report(args.experiment, args.seconds, args.repeats, contention)


def vec_env(experiment: str, steps: int, threads: int | None):
    return gym.make_vec(ENV_ID, num_envs=N_VEC, vectorization_mode="vector_entry_point",
                        experiment=experiment, max_episode_steps=steps, threads=threads)


def report(experiment: str, sec: float, rep: int, contention: sustained.Contention) -> None:
    ours = WallPushEnv(experiment=experiment)
    cfg = ours.cfg
    rng = np.random.default_rng(0)
    acts = rng.integers(0, cfg.control.n_actions, 4096)
    vec_acts = rng.integers(0, cfg.control.n_actions, (256, N_VEC))
    nsub, steps = cfg.simulation.substeps_per_step, cfg.episodes.steps
    auto = vec_env(experiment, steps, None)
    threads = kernels.thread_count()

    # the Python overhead alone: steps of one substep, so that the physics is ~1 % of them
    one = [f"simulation.step_duration={cfg.simulation.dt}"]
    tiny = WallPushEnv(experiment=experiment, overrides=one)
    f = sustained.measure({
        "tiny_phys": physics(tiny.cfg),
        "tiny": single(tiny, acts),
        "tiny_made": single(gym.make(ENV_ID, experiment=experiment, overrides=one,
                                     max_episode_steps=tiny.cfg.episodes.steps), acts),
        "phys": physics(cfg),
        "raw": single(ours, acts),
        "made": single(gym.make(ENV_ID, experiment=experiment, max_episode_steps=steps), acts),
        "vec": vector(auto, vec_acts),
        "vec_serial": vector(vec_env(experiment, steps, 1), vec_acts),
        "vec_threaded": vector(vec_env(experiment, steps, threads), vec_acts),
        "acro": single(gym.make("Acrobot-v1"), rng.integers(0, 3, 4096)),
        "acro_vec": vector(gym.make_vec("Acrobot-v1", num_envs=N_VEC,
                                        vectorization_mode="sync"),
                           rng.integers(0, 3, (256, N_VEC))),
    }, sec, rep)
    us = 1e6
    over = us / f["tiny"].median - us / f["tiny_phys"].median
    over_made = us / f["tiny_made"].median - us / f["tiny_phys"].median
    print(f"environment speed, experiment {cfg.name} ({nsub} substeps of "
          f"{cfg.simulation.dt * 1e3:g} ms per env-step, {cfg.simulation.integrator}), "
          f"median of {rep} windows of {sec:g} s, {contention.text()}, "
          f"{len(os.sched_getaffinity(0))} CPUs, {threads} numba threads:")

    def line(label: str, key: str, per: str) -> None:
        fig = f[key]
        per_us = us / fig.median * (N_VEC if "vector" in per else 1)
        print(f"  {label:40s}: {fig.median:10,.0f} env-steps/s ({per_us:7.1f} us {per}; "
              f"worst {fig.worst:,.0f}; {fig.load_text()})")

    line("physics alone (kernel, 256 copies)", "phys", "per step")
    line("WallPushEnv unwrapped", "raw", "per step")
    line("WallPushEnv via gymnasium.make", "made", "per step")
    print(f"  Python overhead per step beyond the physics (measured on 1-substep steps): "
          f"unwrapped {over:.2f} us (target <= 5), via gymnasium.make {over_made:.2f} us")
    line(f"WallPushVectorEnv x{N_VEC}, threads=None", "vec", "per vector step")
    line(f"WallPushVectorEnv x{N_VEC}, threads=1", "vec_serial", "per vector step")
    line(f"WallPushVectorEnv x{N_VEC}, threads={threads}", "vec_threaded", "per vector step")
    line("Acrobot-v1 via gymnasium.make", "acro", "per step")
    line(f"Acrobot-v1 make_vec sync x{N_VEC} (anchor)", "acro_vec", "per vector step")
    chooser = auto.unwrapped.chooser
    if chooser is not None:
        print(f"  threads=None chose {auto.unwrapped.stepping_threads} thread(s) at the end, "
              f"{chooser.switches} switch(es) after its first calibration")
    target = 7 if contention.process is not None else 10
    for label, key in (("threads=None", "vec"), ("threads=1", "vec_serial"),
                       (f"threads={threads}", "vec_threaded")):
        print(f"  ratio WallPushVectorEnv ({label}) / Acrobot sync vector env: "
              f"{sustained.ratio_text(f[key], f['acro_vec'])}"
              + (f" (target >= {target}x)" if key == "vec" else ""))
    print(f"  ratio WallPushEnv (make) / Acrobot-v1 (make): "
          f"{sustained.ratio_text(f['made'], f['acro'])}")


if __name__ == "__main__":
    main()
