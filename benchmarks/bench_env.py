"""Environment speed: env-steps per second of WallPushEnv and WallPushVectorEnv beside
Gymnasium's own Acrobot-v1, all measured in the same run.

    python benchmarks/bench_env.py [--seconds 0.005] [--repeats 100] [--experiment thesis]

One step of ours is one learning step (``thesis``: 0.1 s = 100 substeps of 1 ms); one
Acrobot-v1 step is one 0.2 s RK4 step of its own.  The contenders run in turn, ``--repeats``
times each; many short runs, and the best rate of each, keep a busy machine's preemptions
out of the figures.  Prints:

- the physics alone: ``kernels.env_step_many`` over 256 copies in one compiled call, per
  env-step (no Python in the loop);
- the single env, unwrapped and through ``gymnasium.make`` (its checker and order wrappers),
  and its Python overhead per step beyond the physics [us] (target <= 5 us unwrapped),
  measured on steps of one substep (``simulation.step_duration = dt``), where the physics is
  a small, separately timed part, so that the noise of the physics does not swamp it;
- the vector env with 64 copies (``make_vec(..., vectorization_mode="vector_entry_point")``);
- Acrobot-v1 single (``gymnasium.make``) and ``make_vec(..., vectorization_mode="sync")`` x64;
- the ratio of our vector env to Acrobot's sync vector env (target >= 5).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import forcerl_cli  # noqa: F401  (registers forcerl/WallPush-v0)
from forcerl_cli.envs import ENV_ID, WallPushEnv
from forcerl_cli.sim import kernels
from forcerl_cli.sim import layouts as lay

N_VEC = 64


def sized(fn, seconds: float) -> int:
    """The ``n`` for which ``fn(n)`` takes about ``seconds`` (after a warm-up call)."""
    fn(10)  # compiled code loaded, caches warm
    n = 10
    while True:
        t0 = time.perf_counter()
        fn(n)
        dt = time.perf_counter() - t0
        if dt > 0.002:
            return max(1, int(n * seconds / dt))
        n *= 4


def best_rates(contenders: dict, seconds: float, repeats: int) -> dict[str, float]:
    """Largest steps per second of each ``fn(n) -> steps done``, the contenders timed in
    turn ``repeats`` times, so that a busy machine slows them alike."""
    sizes = {name: sized(fn, seconds) for name, fn in contenders.items()}
    best = dict.fromkeys(contenders, 0.0)
    for _ in range(repeats):
        for name, fn in contenders.items():
            t0 = time.perf_counter()
            steps = fn(sizes[name])
            best[name] = max(best[name], steps / (time.perf_counter() - t0))
    return best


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
    ap.add_argument("--seconds", type=float, default=0.005, help="length of one timed run [s]")
    ap.add_argument("--repeats", type=int, default=100)
    ap.add_argument("--experiment", default="thesis")
    args = ap.parse_args()
    sec, rep = args.seconds, args.repeats
    ours = WallPushEnv(experiment=args.experiment)
    cfg = ours.cfg
    rng = np.random.default_rng(0)
    acts = rng.integers(0, cfg.control.n_actions, 4096)
    vec_acts = rng.integers(0, cfg.control.n_actions, (256, N_VEC))
    nsub = cfg.simulation.substeps_per_step

    # the Python overhead alone: steps of one substep, so that the physics is ~1 % of them
    tiny = WallPushEnv(experiment=args.experiment,
                       overrides=[f"simulation.step_duration={cfg.simulation.dt}"])
    r = best_rates({
        "tiny_phys": physics(tiny.cfg),
        "tiny": single(tiny, acts),
        "tiny_made": single(gym.make(ENV_ID, experiment=args.experiment,
                                     overrides=[f"simulation.step_duration={cfg.simulation.dt}"],
                                     max_episode_steps=tiny.cfg.episodes.steps), acts),
        "phys": physics(cfg),
        "raw": single(ours, acts),
        "made": single(gym.make(ENV_ID, experiment=args.experiment,
                                max_episode_steps=cfg.episodes.steps), acts),
        "vec": vector(gym.make_vec(ENV_ID, num_envs=N_VEC,
                                   vectorization_mode="vector_entry_point",
                                   experiment=args.experiment,
                                   max_episode_steps=cfg.episodes.steps), vec_acts),
        "acro": single(gym.make("Acrobot-v1"), rng.integers(0, 3, 4096)),
        "acro_vec": vector(gym.make_vec("Acrobot-v1", num_envs=N_VEC,
                                        vectorization_mode="sync"),
                           rng.integers(0, 3, (256, N_VEC))),
    }, sec, rep)
    phys, raw, made, vec, acro, acro_vec = (r[k] for k in ("phys", "raw", "made", "vec", "acro",
                                                          "acro_vec"))
    us = 1e6
    over = us / r["tiny"] - us / r["tiny_phys"]
    over_made = us / r["tiny_made"] - us / r["tiny_phys"]
    print(f"environment speed, experiment {cfg.name} ({nsub} substeps of "
          f"{cfg.simulation.dt * 1e3:g} ms per env-step, {cfg.simulation.integrator}), "
          f"best of {rep}:")
    print(f"  physics alone (kernel, 256 copies) : {phys:12,.0f} env-steps/s "
          f"({us / phys:6.2f} us/step, {1e9 / phys / nsub:.1f} ns/substep)")
    print(f"  WallPushEnv unwrapped              : {raw:12,.0f} env-steps/s "
          f"({us / raw:6.2f} us/step)")
    print(f"  WallPushEnv via gymnasium.make     : {made:12,.0f} env-steps/s "
          f"({us / made:6.2f} us/step)")
    print(f"  Python overhead per step beyond the physics (measured on 1-substep steps): "
          f"unwrapped {over:.2f} us (target <= 5), via gymnasium.make {over_made:.2f} us")
    print(f"  WallPushVectorEnv x{N_VEC}             : {vec:12,.0f} env-steps/s "
          f"({us / vec * N_VEC:6.1f} us per vector step)")
    print(f"  Acrobot-v1 via gymnasium.make      : {acro:12,.0f} env-steps/s "
          f"({us / acro:6.2f} us/step)")
    print(f"  Acrobot-v1 make_vec sync x{N_VEC}      : {acro_vec:12,.0f} env-steps/s "
          f"({us / acro_vec * N_VEC:6.1f} us per vector step)")
    print(f"  ratio WallPushVectorEnv / Acrobot sync vector env: {vec / acro_vec:.1f}x "
          "(target >= 5)")
    print(f"  ratio WallPushEnv (make) / Acrobot-v1 (make): {made / acro:.2f}x")


if __name__ == "__main__":
    main()
