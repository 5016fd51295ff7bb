"""The spatial arm's physics figures of docs/spatial.md, each measured by one subcommand.

    python benchmarks/spatial_physics.py press      # straight down above the opening
    python benchmarks/spatial_physics.py chatter    # contact damping 100 and 350, two cones
    python benchmarks/spatial_physics.py hop        # sliding, frictional damping off and on
    python benchmarks/spatial_physics.py walk [scene.key=value ...]   # random policies
    python benchmarks/spatial_physics.py speed      # substeps per second, one thread

Overrides (``walk``, ``press``) are ``SECTION.KEY=VALUE`` of the scene, controller, control,
simulation or episodes sections of the default experiment.
Success and contact figures are deterministic (seeded); speed depends on the machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from forcerl_cli.config.spatial import SpatialConfig
from forcerl_cli.sim import spatial_reference as ref
from forcerl_cli.sim.spatial import SpatialArm


def configured(overrides: list[str], **scene) -> SpatialConfig:
    cfg = SpatialConfig()
    sections: dict[str, dict[str, float]] = {"scene": dict(scene)}
    for item in overrides:
        key, value = item.split("=", 1)
        section, name = key.split(".", 1)
        sections.setdefault(section, {})[name] = int(value) if value.isdigit() else float(value)
    return dataclasses.replace(cfg, **{s: dataclasses.replace(getattr(cfg, s), **v)
                                       for s, v in sections.items()})


def press(cfg: SpatialConfig, n: int = 16, seed: int = 1) -> None:
    """Tools started above the opening's centre, the start box's heights, pushed along -z."""
    arm = SpatialArm(cfg, n_copies=n)
    R, p = arm.plate(0)
    sc = cfg.scene
    above = p + R @ np.array([sc.opening_u, sc.opening_v, 0.0])
    rng = np.random.default_rng(seed)
    for i in range(n):
        arm.reset(i, (above[0], above[1], arm.sample_start(rng)[2]))
    first = np.full(n, -1)
    for k in range(60):
        _, s, _ = arm.step(np.full(n, len(arm.directions) - 1))
        first[(first < 0) & s] = k + 1
    times = first[first > 0] * cfg.simulation.step_duration
    span = f"after {times.min():.2f} to {times.max():.2f} s" if times.size else "never"
    print(f"straight down above the opening, {n} starts: success {span} ({times.size}/{n} in "
          f"{60 * cfg.simulation.step_duration:g} s)")


def _substeps(arm: SpatialArm, force: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` reference substeps of copy 0 under ``force``: the floor's force and the number
    of contacts after each."""
    c = ref.Copy(arm.models[0], arm.datas[0], arm.P[0], arm.C[0], arm.info.dofs,
                 arm.info.qadr, arm.info.home)
    f, contacts = np.zeros(n), np.zeros(n)
    for j in range(n):
        ref.substep(c, force)
        f[j], contacts[j] = c["floor_force"], arm.datas[0].ncon
    return f, contacts


def chatter() -> None:
    """A tool pushed down with 10 N on the recess floor, at two contact dampings, with
    pyramidal and with elliptic friction cones."""
    for cone, b in ((0, 100.0), (0, 350.0), (1, 100.0), (1, 350.0)):
        arm = SpatialArm(configured([], contact_damping=b), n_copies=1)
        arm.models[0].opt.cone = cone  # mjtCone: 0 pyramidal, 1 elliptic (the scene's)
        arm.reset(0, (0.58, -0.02, 0.30))
        ever = False
        for _ in range(30):
            ever = ever or bool(arm.step(np.array([[0.0, 0.0, -10.0]]))[1][0])
        f, contacts = _substeps(arm, np.array([0.0, 0.0, -10.0]), 200)
        print(f"{('pyramidal', 'elliptic')[cone]} cones, contact_damping {b:g}: floor force "
              f"{f.min():.2f} to {f.max():.2f} N over 200 substeps after 1.5 s, in contact "
              f"{(contacts > 0).mean():.0%} of them; success within 1.5 s: {ever}")


def hop() -> None:
    """A tool sliding on the plate (surface task, 15 N at 47 degrees from the normal), with
    MuJoCo's default frictional damping (that of the normal) and with forcerl's."""
    cfg = dataclasses.replace(configured([], task="surface"), control=dataclasses.replace(
        SpatialConfig().control, force=15.0))
    for label, default in (("MuJoCo's default solreffriction", True),
                           ("solreffriction (-1, -3)", False)):
        arm = SpatialArm(cfg, n_copies=1)
        if default:
            arm.models[0].pair_solreffriction[:] = 0.0  # 0: the normal's solref
        arm.reset(0, (0.55, 0.0, 0.29))
        for _ in range(12):
            arm.step(np.array([len(arm.directions) - 1]))
        normal = -arm.directions[:, 2] * 15.0
        slide = int(np.argmin(np.abs(normal - cfg.scene.target_force)))
        f, contacts = _substeps(arm, arm.directions[slide] * 15.0, 300)
        f, contacts = f[100:], contacts[100:]
        print(f"{label}: plate force mean {f.mean():.2f} N, {f.min():.2f} to {f.max():.2f} N, "
              f"in contact {contacts.mean():.0%} of 200 substeps ({normal[slide]:.1f} N "
              "commanded into the plate)")


def walk(cfg: SpatialConfig, episodes: int = 128, n: int = 16, seed: int = 7) -> None:
    """Random policies from the start box, 60 steps: uniform over every direction, and over
    the directions pointing down (z < -0.2)."""
    arm = SpatialArm(cfg, n_copies=n)
    lower = np.flatnonzero(arm.directions[:, 2] < -0.2)
    for name, pool in (("every direction", np.arange(len(arm.directions))),
                       (f"the {len(lower)} directions with z < -0.2", lower)):
        rng = np.random.default_rng(seed)
        succeeded = latched = 0
        for _ in range(episodes // n):
            for i in range(n):
                arm.reset(i, arm.sample_start(rng))
            done, lat = np.zeros(n, bool), np.zeros(n, bool)
            for _ in range(cfg.episodes.steps):
                done |= arm.step(rng.choice(pool, n))[1]
                lat |= np.array([arm.carry(i)["latch"] > 0 for i in range(n)])
            succeeded += int(done.sum())
            latched += int(lat.sum())
        print(f"uniform over {name}: success {succeeded}/{episodes}, latched "
              f"{latched}/{episodes} (seed {seed})")


def speed(steps: int = 400) -> None:
    """Learning steps of random directions, one thread: ms per copy-step, substeps/s, in
    wall time and in CPU time (less sensitive to other jobs on the machine)."""
    for n in (1, 16):
        arm = SpatialArm(SpatialConfig(), n_copies=n)
        rng = np.random.default_rng(0)
        for i in range(n):
            arm.reset(i, arm.sample_start(rng))
        actions = rng.integers(0, len(arm.directions), (steps, n))
        arm.step(actions[0])
        t, cpu = time.perf_counter(), time.process_time()
        for k in range(steps):
            arm.step(actions[k])
        el, cpu = time.perf_counter() - t, time.process_time() - cpu
        per = arm.cfg.simulation.substeps
        print(f"{n} copies: {el / steps / n * 1e3:.3f} ms per copy-step ({per} substeps), "
              f"{steps * n * per / el:,.0f} substeps/s; CPU time {cpu / steps / n * 1e3:.3f} "
              f"ms, {steps * n * per / cpu:,.0f} substeps per CPU second")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("press", "chatter", "hop", "walk", "speed"))
    ap.add_argument("overrides", nargs="*", help="SECTION.KEY=VALUE, e.g. scene.clearance=0.008")
    args = ap.parse_args()
    if args.what == "press":
        press(configured(args.overrides))
    elif args.what == "walk":
        walk(configured(args.overrides))
    else:
        {"chatter": chatter, "hop": hop, "speed": speed}[args.what]()


if __name__ == "__main__":
    main()
