"""The physics engines side by side, in one run: cost per substep and per learning step
(docs/engines.md, "Speed").

Contenders, each timed in windows of at least ``--seconds`` (a rate: work done in the window
over its length), in turn, repeated ``--repeats`` times; the median is reported with the
slowest repeat and the 1-minute load average over the windows:

- ``native``: the native compiled rollout (``CompiledArm.rollout``, always +x, no record);
- ``mujoco``: the same rollout on the MuJoCo engine (``mujoco_kernels.rollout``: MuJoCo's
  split step with the native wall law, from the compiled loop);
- ``mj_step1+2 loop``: MuJoCo's split step alone, from the same compiled loop, no wall law
  (``MujocoArm.plain_steps``);
- ``mujoco.rollout``: MuJoCo's own ``mj_step`` loop in C (``mujoco.rollout.rollout``, one
  thread, the scene with its contact wall), the floor;
- per learning step: one Python call of the native ``kernels.learning_step`` and of the
  MuJoCo engine's ``learning_step`` (100 substeps each).

With ``--vector``, three vector envs of 64 copies, each stepped with random actions, in
env steps per second of all copies: Gymnasium's ``Reacher-v5`` (MuJoCo, 2 substeps of 10 ms
a step; needs ``imageio``, Gymnasium's MuJoCo extra) in Gymnasium's sync vector env, the
thesis task's ``WallPushEnv`` on the MuJoCo engine in the same sync vector env (100 substeps
of 1 ms a step), ``WallPushVectorEnv`` on MuJoCo (its copies in one compiled call or on
threads, as its chooser measures) and the native ``WallPushVectorEnv``.

Before the timings it prints the push oracle's events (always +x from q = (1, 1), 3 s) on
the native engine, the MuJoCo engine and MuJoCo's own contact wall (``mujoco_contact``: the
scene's boxes with ``solref`` (-k, -b), no native law), read from the substep record.

Run: ``nice -n 5 python benchmarks/bench_engines.py`` (``--seconds 1 --repeats 5``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def _window(work: Callable[[], int], seconds: float) -> float:
    """Units of ``work`` per second over a window of at least ``seconds``."""
    done, t0 = 0, time.perf_counter()
    while True:
        done += work()
        t = time.perf_counter() - t0
        if t >= seconds:
            return done / t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="one window [s] (>= 1)")
    ap.add_argument("--repeats", type=int, default=5, help="windows per figure (>= 5)")
    ap.add_argument("--vector", action="store_true",
                    help="also time vector envs of 64 copies (Reacher-v5 needs imageio)")
    args = ap.parse_args(argv)
    if args.seconds < 1.0 or args.repeats < 5:
        ap.error("--seconds must be >= 1 and --repeats >= 5 (sustained figures)")

    import mujoco
    import mujoco.rollout

    from forcerl_cli import load_experiment
    from forcerl_cli.sim import kernels
    from forcerl_cli.sim import layouts as lay
    from forcerl_cli.sim.compiled import CompiledArm, start_state
    from forcerl_cli.sim.mujoco_engine import MujocoArm

    cfg = load_experiment("thesis")
    cfg_mj = load_experiment("thesis", ["simulation.engine=mujoco"])
    plus_x = (cfg.control.n_actions - 1) // 2
    n = 3000  # the push oracle's 3 s: free motion, contact, the recess
    native, on_mj, raw = CompiledArm(cfg), CompiledArm(cfg_mj), MujocoArm(cfg_mj)
    rng = np.random.default_rng(0)

    def rollout(arm: CompiledArm) -> Callable[[], int]:
        return lambda: arm.rollout((1.0, 1.0), n, policy=lay.POLICY_CONSTANT, action=plus_x,
                                   rng=rng).summary.substeps

    st0 = start_state((1.0, 1.0))

    def plain() -> int:
        return len(raw.plain_steps(st0, n, cfg.control.force, 0.0))

    scene = mujoco.MjModel.from_xml_string(raw.xml)
    data = [mujoco.MjData(scene)]
    state0 = np.zeros((1, mujoco.mj_stateSize(scene, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
    mujoco.mj_getState(scene, data[0], state0[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    ctrl = np.zeros((1, n, scene.nu))
    ctrl[:, :, 0] = cfg.control.force

    def c_loop() -> int:
        mujoco.rollout.rollout(scene, data, state0, ctrl)
        return n

    p = native.p
    rk4 = kernels.integrator_arg(p)
    st_n, st_m = start_state((1.0, 1.0)), start_state((1.0, 1.0))

    def step_native() -> int:
        st_n[:] = st0
        for _ in range(30):
            kernels.learning_step(p, st_n, plus_x, rk4)
        return 30

    def step_mujoco() -> int:
        st_m[:] = st0
        for _ in range(30):
            raw.learning_step(st_m, plus_x)
        return 30

    print("# push oracle [s]: first x > x1, latch on, success; max hold [substeps], "
          "penetration of the floor while latched [m]")
    contact = MujocoArm(cfg_mj, mujoco_contact=True)
    for name, run in (("native", native.rollout), ("mujoco", on_mj.rollout),
                      ("mujoco contact", None)):
        if run is None:
            rec = lay.RECORD.zeros(n)
            contact.rollout(contact.p, start_state((1.0, 1.0)), n, lay.POLICY_CONSTANT,
                            np.zeros(1, np.int64), plus_x, np.zeros(1, np.int64), False, rng,
                            rec, True, False)
            r = lay.RECORD.rows(rec)
        else:
            r = run((1.0, 1.0), n, policy=lay.POLICY_CONSTANT, action=plus_x, rng=rng,
                    record=True).record
        def first(mask: np.ndarray) -> str:
            return f"{np.argmax(mask) * cfg.simulation.dt:.3f}" if mask.any() else "never"

        on = r["in_recess"] > 0
        depth = (r["x"] - cfg.wall.x2)[on & (r["x"] > cfg.wall.x2 - 1e-3)]
        print(f"{name:<15} {first(r['x'] > cfg.wall.x1):>6} {first(on):>6} "
              f"{first(r['hold'] > cfg.simulation.hold_substeps):>6} {r['hold'].max():>5.0f} "
              f"{np.median(depth) if depth.size else float('nan'):>10.2e}")
    substep = {"native": rollout(native), "mujoco": rollout(on_mj),
               "mj_step1+2 loop": plain, "mujoco.rollout (C)": c_loop}
    step = {"native": step_native, "mujoco": step_mujoco}
    for work in [*substep.values(), *step.values()]:  # compile or load every kernel first
        work()
    rates: dict[str, list[float]] = {k: [] for k in [*substep, *(f"step {s}" for s in step)]}
    loads = []
    for _ in range(args.repeats):
        loads.append(os.getloadavg()[0])
        for name, work in substep.items():
            rates[name].append(_window(work, args.seconds))
        for name, work in step.items():
            rates[f"step {name}"].append(_window(work, args.seconds))
    loads.append(os.getloadavg()[0])
    if args.vector:
        _vectors(args)
    print(f"# {mujoco.__version__=}, {args.repeats} windows of >= {args.seconds:g} s each, "
          f"1-min load average {min(loads):.1f}-{max(loads):.1f}, {os.cpu_count()} CPUs")
    print(f"{'contender':<22} {'median':>12} {'slowest':>12}")
    for name, r in rates.items():
        unit = "us/step" if name.startswith("step") else "ns/substep"
        scale = 1e6 if name.startswith("step") else 1e9
        print(f"{name:<22} {scale / statistics.median(r):>9.0f} {unit:<10} "
              f"{scale / min(r):>7.0f}")
    return 0


def _vectors(args: argparse.Namespace, n: int = 64) -> None:
    """Env steps per second of all ``n`` copies, Reacher-v5 against the thesis task."""
    import gymnasium as gym

    from forcerl_cli.envs.vector import WallPushVectorEnv
    from forcerl_cli.envs.wallpush import WallPushEnv

    def wallpush() -> WallPushEnv:
        return WallPushEnv(experiment="thesis", overrides=["simulation.engine=mujoco"])

    envs = {"Reacher-v5, sync": gym.make_vec("Reacher-v5", n, vectorization_mode="sync"),
            "WallPush on MuJoCo, sync": gym.vector.SyncVectorEnv([wallpush] * n),
            "WallPush MuJoCo vector": WallPushVectorEnv(n, experiment="thesis", overrides=[
                "simulation.engine=mujoco"]),
            "WallPush native vector": WallPushVectorEnv(n, experiment="thesis")}
    rates: dict[str, list[float]] = {k: [] for k in envs}
    for env in envs.values():  # reset, and step until every kernel is compiled or loaded
        env.reset(seed=0)
        env.action_space.seed(0)
        for _ in range(60):  # (the vector env's chooser measures both of its kernels)
            env.step(env.action_space.sample())

    def stepper(env: Any) -> Callable[[], int]:
        def work() -> int:
            env.step(env.action_space.sample())
            return n
        return work

    loads = []
    for _ in range(args.repeats):
        loads.append(os.getloadavg()[0])
        for name, env in envs.items():
            rates[name].append(_window(stepper(env), args.seconds))
    print(f"# vector envs of {n} copies, load {min(loads):.1f}-{max(loads):.1f}")
    for name, r in rates.items():
        print(f"{name:<26} {statistics.median(r):>10.0f} env steps/s (slowest {min(r):.0f})")


if __name__ == "__main__":
    sys.exit(main())
