"""Where the spatial arm's learning step spends its time: the kernels' learning step of 64
copies with ``mj_step1`` and ``mj_step2`` replaced by MuJoCo's public stages in their order
(``mj_fwdPosition`` by its parts), each stage timed by the thread's CPU clock
(``clock_gettime``), beside the controller, the latch and the step's end.

    python benchmarks/spatial_stages.py [--experiment panda] [--steps 400]

The Panda at 5 substeps per step (``simulation.step_duration`` = 5 x ``simulation.dt``, as
``bench_spatial.py`` compares it with Pusher-v5), random actions, every copy restarted after
``episodes.steps`` steps.  Prints the learning step's CPU time through the kernels
themselves, then each stage's microseconds and share; the clock's own cost (measured) is
taken off each stage once per call, so the smallest rows are within a few tenths of a
microsecond of zero and the rows' sum moves with that estimate (their shares much less).
CPU time: it holds on a loaded machine.  The integration stage is the one the stepped model
names (``mj_Euler`` or ``mj_implicit``).
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np
from numba import njit, types

from forcerl_cli import load_experiment
from forcerl_cli.sim import layouts
from forcerl_cli.sim import spatial_kernels as sk
from forcerl_cli.sim.spatial import SpatialArm

STEP1 = ("mj_checkPos", "mj_checkVel", "mj_kinematics", "mj_comPos", "mj_camlight", "mj_flex",
         "mj_tendon", "mj_makeM", "mj_factorM", "mj_collision", "mj_makeConstraint",
         "mj_island", "mj_projectConstraint", "mj_transmission", "mj_sensorPos",
         "mj_energyPos", "mj_comVel", "mj_passive", "mj_referenceConstraint", "mj_rne",
         "mj_sensorVel", "mj_energyVel")
STEP2 = ("mj_fwdActuation", "mj_fwdAcceleration", "mj_fwdConstraint", "mj_sensorAcc",
         "mj_checkAcc")
OURS = ("tool Jacobian, velocity, latch", "controller (into qfrc_applied)")
END = ("floor force, hold counter", "step's end: mj_kinematics + mj_comPos",
       "step's end: Jacobian, latch")

_clock = types.ExternalFunction("clock_gettime", types.int32(types.int32, types.intp))
_rne = types.ExternalFunction("mj_rne", types.void(types.intp, types.intp, types.int32,
                                                   types.intp))
_tendon_bias = types.ExternalFunction("mj_tendonBias", types.void(types.intp, types.intp,
                                                                  types.intp))
THREAD_CPUTIME = 3  # CLOCK_THREAD_CPUTIME_ID


@njit
def now(buf):
    """The thread's CPU time [ns]."""
    _clock(np.int32(THREAD_CPUTIME), buf.ctypes.data)
    return buf[0] * 1_000_000_000 + buf[1]


def build(integrator: str):
    """The timed learning step (``batch``) and the clock's cost (``empty``), compiled for the
    stages above and ``integrator``: the stages are MuJoCo functions called by name, so the
    substep's source is written out here, one timed call a line."""
    stages2 = (*STEP2, integrator)
    ext = {n: types.ExternalFunction(n, types.void(types.intp, types.intp))
           for n in STEP1 + stages2 if n != "mj_rne"}
    env = {"np": np, "njit": njit, "sk": sk, "now": now, "_rne": _rne, "_tb": _tendon_bias,
           "OK": layouts.OK, "BLOWN_UP": layouts.BLOWN_UP,
           **{k: getattr(layouts, k) for k in dir(layouts) if k.startswith("SC_")},
           **{"e_" + k: v for k, v in ext.items()}}

    def timed(calls: str, slot: int) -> str:
        return f"    {calls}; t1 = now(b); T[{slot}] += t1 - t0; t0 = t1\n"

    # a[7] is the copy's qfrc_bias: mj_fwdVelocity ends with mj_rne and mj_tendonBias into it
    part1 = "".join(timed("_rne(a[0], a[1], np.int32(0), a[7]); _tb(a[0], a[1], a[7])"
                          if n == "mj_rne" else f"e_{n}(a[0], a[1])", i)
                    for i, n in enumerate(STEP1))
    o = len(STEP1) + len(OURS)
    part2 = "".join(timed(f"e_{n}(a[0], a[1])", o + i) for i, n in enumerate(stages2))
    end = o + len(stages2)
    source = f"""
@njit
def substep(p, c, F, a, dofs, qadr, home, w, T, b):
    J, X, A, tau, vel = w
    qpos = sk._view(a[sk.A_QPOS], int(p[sk.P_NQ]))
    qvel = sk._view(a[sk.A_QVEL], int(p[sk.P_NV]))
    qfrc = sk._view(a[sk.A_QFRC], int(p[sk.P_NV]))
    sx = sk._view(a[sk.A_SITE_XPOS], 3 * int(p[sk.P_NSITE]))
    sens = sk._view(a[sk.A_SENSOR], int(p[sk.P_NSENSOR]))
    t0 = now(b)
{part1}
    sk._jac_site(a[0], a[1], J.ctypes.data, 0, np.int32(int(p[sk.P_SITE])))
    vel[0], vel[1], vel[2] = sk._tool_velocity(J, qvel)
    s = 3 * int(p[sk.P_SITE])
    u, v, h = sk._local(p, sx[s], sx[s + 1], sx[s + 2])
    latch = sk.latch_after(p, c[SC_LATCH] != 0.0, u, v, h)
    c[SC_LATCH] = 1.0 if latch else 0.0
    t1 = now(b); T[{len(STEP1)}] += t1 - t0; t0 = t1
    sk.controller(p, a, J, qpos, qvel, dofs, qadr, home, F, vel, tau, X, A)
    for i in range(dofs.shape[0]):
        qfrc[dofs[i]] = tau[i]
    c[SC_APPLIED_X], c[SC_APPLIED_Y], c[SC_APPLIED_Z] = F[0], F[1], F[2]
    t1 = now(b); T[{len(STEP1) + 1}] += t1 - t0; t0 = t1
{part2}
    f = sens[int(p[sk.P_TOUCH])]
    c[SC_FLOOR_FORCE] = f
    if p[sk.P_TASK] == sk.TASK_PLATE:
        c[SC_HOLD] = c[SC_HOLD] + 1.0 if latch and f >= p[sk.P_FTHR] else 0.0
    t1 = now(b); T[{end}] += t1 - t0
    return np.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)


@njit
def learning_step(p, c, F, a, dofs, qadr, home, T, b):
    w = sk._work(int(p[sk.P_NV]), dofs.shape[0])
    U = np.empty(3)
    U[0], U[1], U[2] = c[SC_CMD_X], c[SC_CMD_Y], c[SC_CMD_Z]
    c[SC_CMD_X], c[SC_CMD_Y], c[SC_CMD_Z] = F[0], F[1], F[2]
    for j in range(int(p[sk.P_NSUB])):
        if j == int(p[sk.P_DELAY]):
            U[0], U[1], U[2] = F[0], F[1], F[2]
        if not substep(p, c, U, a, dofs, qadr, home, w, T, b) <= p[sk.P_VMAX]:
            return BLOWN_UP
    t0 = now(b)
    sk._kinematics(a[0], a[1])
    sk._com_pos(a[0], a[1])
    t1 = now(b); T[{end + 1}] += t1 - t0; t0 = t1
    sk.finish(p, c, a, w)  # its kinematics again: taken off below
    t1 = now(b); T[{end + 2}] += t1 - t0
    return OK


@njit
def batch(P, C, F, A, dofs, qadr, home, T, b):
    for i in range(P.shape[0]):
        learning_step(P[i], C[i], F[i], A[i], dofs, qadr, home, T, b)


@njit
def empty(T, b, n):
    t0 = now(b)
    for _ in range(n):
        t1 = now(b); T[0] += t1 - t0; t0 = t1
"""
    exec(source, env)  # noqa: S102  (the source above, with its stage names filled in)
    labels = (*STEP1, *OURS, *stages2, *END)
    return env["batch"], env["empty"], labels


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", default="panda")
    ap.add_argument("--steps", type=int, default=400, help="learning steps of every copy")
    args = ap.parse_args()
    own = load_experiment(args.experiment)
    cfg = load_experiment(args.experiment,
                          [f"simulation.step_duration={5 * own.simulation.dt!r}"])
    n = 64
    arm = SpatialArm(cfg, n_copies=n)
    integrator = ("mj_Euler" if arm.models[0].opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
                  else "mj_implicit")
    batch, empty, labels = build(integrator)
    rng = np.random.default_rng(0)
    A = np.concatenate([arm.A, np.array([[d.qfrc_bias.ctypes.data] for d in arm.datas],
                                        dtype=np.intp)], axis=1)
    T, buf = np.zeros(len(labels), np.int64), np.zeros(2, np.int64)
    probe = np.zeros(1, np.int64)
    empty(probe, buf, 100_000)
    clock_ns = probe[0] / 100_000
    for k in range(args.steps):
        if k % cfg.episodes.steps == 0:
            for i in range(n):
                arm.reset(i, arm.sample_start(rng))
        arm._forces[:] = arm.forces_of(rng.integers(0, cfg.control.n_actions, n))
        batch(arm.P, arm.C, arm._forces, A, arm.info.dofs, arm.info.qadr, arm.info.home, T,
              buf)
    plain = 0.0  # the same steps through the kernels themselves, untimed inside
    every = np.ones(n, dtype=np.bool_)
    rng = np.random.default_rng(0)
    for k in range(args.steps):
        if k % cfg.episodes.steps == 0:
            for i in range(n):
                arm.reset(i, arm.sample_start(rng))
        arm._forces[:] = arm.forces_of(rng.integers(0, cfg.control.n_actions, n))
        t0 = time.process_time()
        sk.batch_step(arm.P, arm.C, arm._forces, arm.A, arm.info.dofs, arm.info.qadr,
                      arm.info.home, every, arm._reward, arm._success, arm._status)
        plain += time.process_time() - t0
    print(f"{args.experiment}: the kernels' learning step of 5 substeps (sk.batch_step, "
          f"{n} copies, random actions, {args.steps} steps each): "
          f"{plain / (args.steps * n) * 1e6:.1f} us of CPU time per copy")
    calls = np.array([cfg.simulation.substeps] * (len(labels) - 2) + [1, 1])
    per = (T / (args.steps * n) - calls * clock_ns) / 1000
    per[-1] -= per[-2]
    total = per.sum()
    print(f"  its stages, timed inside it (the clock's cost, {clock_ns:.0f} ns a call, taken "
          f"off; the rows' sum, {total:.1f} us, moves with that estimate, their shares less):")
    for label, v in zip(labels, per, strict=True):
        print(f"  {label:40s} {v:6.2f} us  {100 * v / total:5.1f} %")


if __name__ == "__main__":
    main()
