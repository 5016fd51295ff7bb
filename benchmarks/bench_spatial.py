"""Spatial speed: the Panda's env and vector env beside Gymnasium's Pusher-v5 (a 7-joint
MuJoCo arm), at equal physics substeps per env step, all measured in the same run.

    python benchmarks/bench_spatial.py [--seconds 1] [--repeats 5] [--contention]
                                       [--experiment panda] [--episode-steps N]

Pusher-v5 steps MuJoCo 5 times per env step (frame_skip 5); for the comparison the spatial
experiment's ``simulation.step_duration`` is set to 5 x ``simulation.dt`` (5 substeps per env
step, instead of the preset's own), and its ``episodes.steps`` so that an episode lasts as
long in simulated time as the experiment's own (``panda``: 40 steps of 50 ms = 200 of 10
ms), so copies restart as often per simulated second as in training; ``--episode-steps N``
sets another length (e.g. 40: five times the restarts, each an IK solve).  Every figure is
sustained (``sustained.py``): the median of ``--repeats`` windows of ``--seconds`` each,
the contenders in turn, with the 1-minute load average over its windows beside it; the
ratios are medians of the per-repeat ratios, with the worst repeat.  ``--contention`` runs
it all while a busy process holds one CPU.  Random actions everywhere (drawn once, before
timing).  Prints, in env-steps/s and
substeps/s:

- Pusher-v5 single (``gymnasium.make``) and ``make_vec(..., vectorization_mode="sync")`` x64:
  the anchor;
- ``SpatialEnv`` single (``gymnasium.make``) and ``SpatialVectorEnv`` x64 (``make_vec``'s
  vector entry point; ``threads=1``, one compiled call per step, and ``threads=2``, the
  calling thread and a worker claiming copies one at a time), 5 substeps per step;
- the face alone (``SpatialArm.step``, one copy, on the calling thread): substeps/s, and the
  cost of one learning step at the experiment's own settings (its ``step_duration``), one
  copy and per copy of 64 stepped together;
- the ratio of our vector env to Pusher-v5's sync vector env (target >= 3x);
- where the time goes, in CPU time per call: ``mj_step`` of either model (ours as the kernels
  step it, and the whole scene), ``mj_forward`` of ours, the face's step of 5 substeps, its
  ``observe`` and its action conversion; and the two vector envs' CPU time per env step in
  alternating windows, with their ratio (CPU time: it holds on a loaded machine, where the
  wall-clock figures do not).
"""

from __future__ import annotations

import argparse
import os
import sys

import gymnasium as gym
import numpy as np
import sustained
from bench_env import single, vector

import forcerl_cli  # noqa: F401  (registers the envs)
from forcerl_cli import load_experiment
from forcerl_cli.registration import PLATE_ENV_ID
from forcerl_cli.sim.spatial import SpatialArm

N_VEC = 64
PUSHER = "Pusher-v5"
PUSHER_SUBSTEPS = 5  # Pusher-v5's frame_skip


def random_actions(space: gym.Space, shape: tuple[int, ...], rng: np.random.Generator
                   ) -> np.ndarray:
    """``shape`` random actions of ``space`` (Discrete or Box), drawn from ``rng``."""
    if isinstance(space, gym.spaces.Discrete):
        return rng.integers(0, int(space.n), shape)
    return rng.uniform(space.low, space.high, (*shape, *space.shape)).astype(space.dtype)


def face(cfg, n_copies: int, rng: np.random.Generator):
    """``SpatialArm.step`` of ``n_copies`` copies from random starts, random actions,
    every copy restarted after ``episodes.steps`` steps (as the envs reset)."""
    arm = SpatialArm(cfg, n_copies=n_copies)
    starts = [arm.sample_start(rng) for _ in range(n_copies)]
    if cfg.control.actions == "discrete":
        acts = rng.integers(0, cfg.control.n_actions, (256, n_copies))
    else:
        acts = rng.uniform(-cfg.control.force, cfg.control.force, (256, n_copies, 3)) / np.sqrt(3)
    state = {"t": cfg.episodes.steps}

    def run(n: int) -> int:
        for k in range(n):
            if state["t"] == cfg.episodes.steps:
                for i, s in enumerate(starts):
                    arm.reset(i, s)
                state["t"] = 0
            arm.step(acts[k % len(acts)])
            state["t"] += 1
        return n * n_copies
    return run


def cpu_us(fn, calls: int = 2000, repeats: int = sustained.MIN_REPEATS) -> float:
    """Median CPU time of one call of ``fn`` [us] (``time.process_time``: what the process
    itself spent, less sensitive to a shared machine than wall time) over ``repeats``."""
    import statistics
    import time

    out = []
    for _ in range(repeats):
        t0 = time.process_time()
        for _ in range(calls):
            fn()
        out.append((time.process_time() - t0) / calls * 1e6)
    return statistics.median(out)


def cpu_ratio(ours, theirs, windows: int = 40) -> tuple[float, float, float, float]:
    """CPU time per env step of two vector envs' runs (``vector``), in alternating short
    windows: (ours [us], theirs [us], the median of the per-window ratios theirs / ours, the
    worst window's ratio); CPU time, so that it holds on a loaded machine."""
    import statistics
    import time

    a, b = [], []
    for _ in range(windows):
        for run, out, n in ((ours, a, 10), (theirs, b, 5)):
            t0 = time.process_time()
            steps = run(n)
            out.append((time.process_time() - t0) / steps * 1e6)
    r = [y / x for x, y in zip(a, b, strict=True)]
    return statistics.median(a), statistics.median(b), statistics.median(r), min(r)


def physics_breakdown(cfg, pusher, ours_vec, pusher_vec, rng: np.random.Generator) -> None:
    """CPU time of MuJoCo's calls on both models, of the face's step (5 substeps) and of the
    two vector envs' steps."""
    import mujoco

    arm = SpatialArm(cfg, n_copies=1)
    m, d = arm.models[0], arm.datas[0]  # the model the kernels step
    whole, wd = arm.model, mujoco.MjData(arm.model)
    pm, pd = pusher.unwrapped.model, pusher.unwrapped.data
    rng1 = np.random.default_rng(1)
    arm.reset(0, arm.sample_start(rng1))
    wd.qpos[:] = d.qpos
    down = np.array([len(arm.directions) - 1])
    obs = np.zeros((1, arm.n_obs))
    print("  CPU time per call (median of 5 x 2000 calls, time.process_time):")
    print(f"    mj_step, the Panda scene as stepped {cpu_us(lambda: mujoco.mj_step(m, d)):6.1f} us "
          f"(the whole scene, robot geoms and implicitfast: "
          f"{cpu_us(lambda: mujoco.mj_step(whole, wd)):.1f} us);  "
          f"mj_step, Pusher-v5's model {cpu_us(lambda: mujoco.mj_step(pm, pd)):6.1f} us;  "
          f"mj_forward, the Panda scene {cpu_us(lambda: mujoco.mj_forward(m, d)):6.1f} us")
    pusher.reset(seed=0)
    a = pusher.action_space.sample()
    print(f"    {PUSHER} env.step (gymnasium.make, {PUSHER_SUBSTEPS} mj_steps and its Python) "
          f"{cpu_us(lambda: pusher.step(a), 50, 5):6.1f} us (50 calls a repeat: within its "
          "100-step episode)")
    arm.reset(0, arm.sample_start(rng))
    print(f"    SpatialArm.step, {cfg.simulation.substeps} substeps, 1 copy "
          f"{cpu_us(lambda: arm.step(down), 500):6.1f} us;  observe "
          f"{cpu_us(lambda: arm.observe(obs)):5.1f} us;  forces_of "
          f"{cpu_us(lambda: arm.forces_of(down)):5.1f} us")
    ours, theirs, ratio, worst = cpu_ratio(
        vector(ours_vec, random_actions(ours_vec.single_action_space, (256, N_VEC), rng)),
        vector(pusher_vec, random_actions(pusher_vec.single_action_space, (256, N_VEC), rng)))
    print(f"    an env step of SpatialVectorEnv x{N_VEC} (threads=1, its autoresets "
          f"included) {ours:6.1f} us of CPU per copy, of {PUSHER} make_vec sync x{N_VEC} "
          f"{theirs:6.1f} us: ratio {ratio:.2f}x (worst of 40 alternating windows "
          f"{worst:.2f}x)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sustained.add_arguments(ap)
    ap.add_argument("--experiment", default="panda")
    ap.add_argument("--episode-steps", type=int, default=None, metavar="N",
                    help="env steps per episode of the spatial envs (default: the experiment's "
                    "episode duration in steps of 5 substeps)")
    args = ap.parse_args()
    sustained.check_arguments(ap, args)
    try:  # Gymnasium's MuJoCo envs import imageio, which only its mujoco extra installs
        import gymnasium.envs.mujoco  # noqa: F401
    except ImportError as e:
        print(f"bench_spatial: {PUSHER} cannot load ({e}): pip install 'gymnasium[mujoco]'",
              file=sys.stderr)
        sys.exit(2)
    with sustained.Contention(args.contention) as contention:
        report(args.experiment, args.seconds, args.repeats, contention, args.episode_steps)


def report(experiment: str, sec: float, rep: int, contention: sustained.Contention,
           episode_steps: int | None = None) -> None:
    own = load_experiment(experiment)
    dt = own.simulation.dt
    if episode_steps is None:  # the experiment's episode duration
        episode_steps = own.episodes.steps * own.simulation.substeps // PUSHER_SUBSTEPS
    five = [f"simulation.step_duration={PUSHER_SUBSTEPS * dt!r}",
            f"episodes.steps={episode_steps}"]
    cfg = load_experiment(experiment, five)
    rng = np.random.default_rng(0)
    ours = gym.make(PLATE_ENV_ID, cfg=cfg)
    ours_vec, ours_vec2 = (gym.make_vec(PLATE_ENV_ID, num_envs=N_VEC, cfg=cfg, threads=k,
                                        vectorization_mode="vector_entry_point")
                           for k in (1, 2))
    pusher = gym.make(PUSHER)
    pusher_vec = gym.make_vec(PUSHER, num_envs=N_VEC, vectorization_mode="sync")
    f = sustained.measure({
        "pusher": single(pusher, random_actions(pusher.action_space, (4096,), rng)),
        "pusher_vec": vector(pusher_vec, random_actions(pusher_vec.single_action_space,
                                                        (256, N_VEC), rng)),
        "ours": single(ours, random_actions(ours.action_space, (4096,), rng)),
        "ours_vec": vector(ours_vec, random_actions(ours_vec.single_action_space,
                                                    (256, N_VEC), rng)),
        "ours_vec2": vector(ours_vec2, random_actions(ours_vec.single_action_space,
                                                      (256, N_VEC), rng)),
        "face5": face(cfg, 1, rng),
        "face_own": face(own, 1, rng),
        "face_own64": face(own, N_VEC, rng),
    }, sec, rep)
    us = 1e6
    print(f"spatial speed, experiment {own.name} (model {own.scene.model}, dt {dt * 1e3:g} ms) "
          f"against {PUSHER} (frame_skip {PUSHER_SUBSTEPS}, dt 10 ms), "
          f"{PUSHER_SUBSTEPS} substeps per env step for both, our episodes {episode_steps} "
          f"steps (Pusher-v5's 100); median of {rep} windows of "
          f"{sec:g} s, {contention.text()}, {len(os.sched_getaffinity(0))} CPUs:")
    print(f"  {'contender':44s} {'env-steps/s':>12s} {'substeps/s':>12s}  (worst; load)")

    def line(label: str, key: str, substeps: int) -> None:
        fig = f[key]
        print(f"  {label:44s} {fig.median:12,.0f} {fig.median * substeps:12,.0f}  "
              f"(worst {fig.worst:,.0f}; {fig.load_text()})")

    line(f"{PUSHER} via gymnasium.make", "pusher", PUSHER_SUBSTEPS)
    line(f"{PUSHER} make_vec sync x{N_VEC} (anchor)", "pusher_vec", PUSHER_SUBSTEPS)
    line("SpatialEnv via gymnasium.make", "ours", PUSHER_SUBSTEPS)
    line(f"SpatialVectorEnv x{N_VEC} (make_vec), threads=1", "ours_vec", PUSHER_SUBSTEPS)
    line(f"SpatialVectorEnv x{N_VEC} (make_vec), threads=2", "ours_vec2", PUSHER_SUBSTEPS)
    line("SpatialArm.step, 1 copy (the face)", "face5", PUSHER_SUBSTEPS)
    nsub = own.simulation.substeps
    print(f"  a learning step at {own.name}'s own settings ({nsub} substeps of "
          f"{dt * 1e3:g} ms = {own.simulation.step_duration * 1e3:g} ms):")
    for label, key in (("1 copy", "face_own"), (f"{N_VEC} copies, per copy", "face_own64")):
        fig = f[key]
        print(f"    {label:42s} {us / fig.median:9.1f} us per step, "
              f"{fig.median * nsub:12,.0f} substeps/s  (worst {us / fig.worst:.1f} us; "
              f"{fig.load_text()})")
    for k, key in ((1, "ours_vec"), (2, "ours_vec2")):
        print(f"  ratio SpatialVectorEnv (threads={k}) / {PUSHER} sync vector env: "
              f"{sustained.ratio_text(f[key], f['pusher_vec'])} (target >= 3x)")
    print(f"  ratio SpatialEnv / {PUSHER} (make): "
          f"{sustained.ratio_text(f['ours'], f['pusher'])}")
    physics_breakdown(cfg, pusher, ours_vec, pusher_vec, rng)


if __name__ == "__main__":
    main()
