"""The spatial arm's named face, ``SpatialArm``: a spatial experiment's scene
(``sim.spatial_scene``) in MuJoCo, ``n_copies`` copies stepped together by the compiled
loops of ``sim.spatial_kernels`` (``docs/spatial.md``).

    arm = SpatialArm(cfg, n_copies=1, draw=None, threads=1)
    arm.reset(i, tool_xyz)           # copy i at rest, posed by IK with its tool at tool_xyz
    reward, success, status = arm.step(actions)   # every copy, one compiled call
                                     # (threads > 1: shared among threads, sim.sharing)
    arm.observe(out)                 # (n_copies, arm.n_obs): layouts.spatial_obs

Each copy has its own MuJoCo model and data (a model per copy, so that a perturbation draw
may change one copy's friction and stiffness, ``set_draw``): ``models[i]`` is the scene as
the kernels step it (``spatial_scene.stepping_model``: without the robot's own geoms, which
touch nothing; the same dynamics bit for bit), ``model`` the whole scene, for views, the IK
and ``frames``.  Each copy has its row of packed parameters
(``pack``: the plate's pose, the task's thresholds, the controller's gains) and its carry
row (``layouts.SPATIAL_CARRY``).  Actions are direction indices into ``directions`` (the
force ``control.force`` along one of them) or forces (n, 3) whose norm is clipped to
``control.force``.

Sensor noise (``perturbation.joint_noise``, ``velocity_noise``, ``ft_noise``) enters the
observations only: each copy draws it from its own stream, ``numpy.random.default_rng(
[cfg.seed, i])`` unless ``seed_noise(i, seed)`` gives another, and only where a noise is
not zero (an unperturbed run draws nothing).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from forcerl_cli.config.spatial import SpatialConfig
from forcerl_cli.errors import ConfigError
from forcerl_cli.sim import kernel_cache, sharing
from forcerl_cli.sim import spatial_kernels as sk
from forcerl_cli.sim.layouts import (
    N_SPATIAL_CARRY,
    SC_APPLIED_X,
    SC_APPLIED_Z,
    SC_FLOOR_FORCE,
    SC_LATCH,
    SPATIAL_CARRY,
    spatial_obs,
)
from forcerl_cli.sim.sharing import Workers
from forcerl_cli.sim.spatial_scene import (
    TOOL_GEOM,
    SceneInfo,
    build_scene,
    contact_law,
    factor,
    goal_of,
    plate_pose,
    quat_of,
    stepping_model,
)

IK_TOLERANCE = 1e-6
"""the start's IK stops within this distance of the target [m]"""
IK_REACH = 1e-3
"""a start the IK cannot bring the tool within this distance of is refused [m]"""
IK_ITERATIONS = 200
IK_DAMPING = 0.05
"""lambda of the IK's damped least squares, (J J^T + lambda^2 I)^-1 [m]"""

NOTICE = ("first run of the spatial arm: compiling its MuJoCo loops into numba's cache, "
          "about 30 s, once (later runs load them in a fraction of a second)")
_announced: list[bool] = []


def announce_if_cold() -> None:
    """``NOTICE`` on stderr, once per process, when no compiled loop of the current
    ``spatial_kernels.py`` is cached (``kernel_cache.is_cold``)."""
    if not _announced:
        _announced.append(True)
        if kernel_cache.is_cold(Path(sk.__file__)):
            kernel_cache.tell(NOTICE)


INTEGRATION = int(mujoco.mjtState.mjSTATE_INTEGRATION)
"""the MuJoCo state a checkpoint keeps (``mj_getState``): everything integration reads"""


def sphere_directions(n: int) -> np.ndarray:
    """``n`` unit directions spread evenly over the sphere (a Fibonacci lattice), both poles
    among them: row 0 is +z, row n - 1 is -z."""
    k = np.arange(n, dtype=np.float64)
    z = 1.0 - 2.0 * k / (n - 1)
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    out = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    out[0], out[-1] = (0.0, 0.0, 1.0), (0.0, 0.0, -1.0)
    return out


def sample_draw(cfg: SpatialConfig, rng: np.random.Generator) -> dict[str, float]:
    """One perturbation draw: uniform in each ranged factor (a delay in whole substeps), in
    the section's field order; a fixed factor takes its value and draws nothing."""
    dt = cfg.simulation.dt
    out: dict[str, float] = {}
    for name in type(cfg.perturbation).__dataclass_fields__:
        f = getattr(cfg.perturbation, name)
        if not f.ranged:
            out[name] = float(f.lo)
        elif name == "delay":
            lo, hi = round(f.lo / dt), round(f.hi / dt)
            out[name] = min(hi, lo + int(rng.random() * (hi - lo + 1))) * dt
        else:
            out[name] = float(f.lo + (f.hi - f.lo) * rng.random())
    return out


def pack(cfg: SpatialConfig, info: SceneInfo, m: mujoco.MjModel,
         draw: Mapping[str, Any] | None = None) -> np.ndarray:
    """The kernels' parameters of one copy (``spatial_kernels.P_*``) under ``draw``."""
    sc, ctl, sim, lr = cfg.scene, cfg.controller, cfg.simulation, cfg.learning
    R, p = plate_pose(cfg, draw)
    goal = goal_of(cfg, R, p)
    out = np.zeros(sk.N_P)
    out[sk.P_TASK] = sk.TASK_PLATE if sc.task == "plate" else sk.TASK_SURFACE
    out[sk.P_NSUB], out[sk.P_DT] = sim.substeps, sim.dt
    out[sk.P_HOLD], out[sk.P_FTHR] = sim.hold_substeps, sim.force_threshold
    out[sk.P_VMAX] = sim.max_tool_speed
    out[sk.P_DELAY] = round(factor(cfg, draw, "delay") / sim.dt)
    out[sk.P_KP], out[sk.P_KD] = ctl.posture_stiffness, ctl.posture_damping
    out[sk.P_LAMBDA], out[sk.P_DX] = sk.LAMBDA, ctl.tool_damping
    out[sk.P_R:sk.P_R + 9] = R.ravel()
    out[sk.P_PX:sk.P_PZ + 1] = p
    out[sk.P_U], out[sk.P_V], out[sk.P_HALF] = sc.opening_u, sc.opening_v, sc.opening_half
    out[sk.P_DEPTH], out[sk.P_RADIUS] = info.depth, sc.tool_radius
    out[sk.P_GX:sk.P_GZ + 1] = goal
    out[sk.P_TARGET], out[sk.P_TOL] = sc.target_force, sc.force_tolerance
    out[sk.P_SLIDE], out[sk.P_BONUS] = sc.slide_distance, lr.success_bonus
    out[sk.P_GAMMA] = lr.gamma
    out[sk.P_REWARD] = sk.REWARD_DEPTH if lr.reward == "depth" else sk.REWARD_PROGRESS
    out[sk.P_SITE], out[sk.P_NQ], out[sk.P_NV] = info.site, m.nq, m.nv
    out[sk.P_NSITE], out[sk.P_NSENSOR] = m.nsite, m.nsensordata
    out[sk.P_FADR], out[sk.P_TADR] = info.force_adr, info.torque_adr
    out[sk.P_TOUCH] = info.touch_adr
    return out


class SpatialArm:
    """``n_copies`` copies of one spatial experiment's arm and scene (module docstring)."""

    def __init__(self, cfg: SpatialConfig, n_copies: int = 1,
                 draw: Mapping[str, Any] | None = None, threads: int = 1):
        if n_copies < 1:
            raise ValueError(f"n_copies = {n_copies}: must be >= 1")
        if not 1 <= threads <= n_copies:
            raise ValueError(f"threads = {threads}: must be from 1 to n_copies = {n_copies}")
        self.threads = threads
        self._workers: Workers | None = None
        from forcerl_cli.sim import mujoco_kernels

        mujoco_kernels.load_library(mujoco)
        announce_if_cold()
        self.cfg = cfg
        self.n = n_copies
        self.model, self.info = build_scene(cfg, draw)
        info = self.info
        lean = stepping_model(cfg, self.model, draw)
        self._tool_geom = lean.geom(TOOL_GEOM).id
        self.models = [lean] + [copy.copy(lean) for _ in range(n_copies - 1)]
        self.datas = [mujoco.MjData(m) for m in self.models]
        self.obs_layout = spatial_obs(info.robot.joints)
        self.n_obs = self.obs_layout.n
        self.obs_names = self.obs_layout.names
        self.n_joints = info.n_joints
        self.directions = sphere_directions(cfg.control.n_actions)
        self.force = cfg.control.force
        self._direction_forces = self.directions * self.force
        self.continuous = cfg.control.actions == "continuous"
        self.P = np.tile(pack(cfg, info, self.model, draw), (n_copies, 1))
        self.C = np.zeros((n_copies, N_SPATIAL_CARRY))
        self.A = np.array([[m._address, d._address, d.qpos.ctypes.data, d.qvel.ctypes.data,
                            d.qfrc_applied.ctypes.data, d.site_xpos.ctypes.data,
                            d.sensordata.ctypes.data]
                           for m, d in zip(self.models, self.datas, strict=True)],
                          dtype=np.intp)
        self._draws: list[Mapping[str, Any] | None] = [draw] * n_copies
        self._noise = [np.random.default_rng([cfg.seed, i]) for i in range(n_copies)]
        self._sigma = np.zeros((n_copies, 3))
        for i in range(n_copies):
            self._set_noise(i, draw)
        self._ik = mujoco.MjData(self.model)
        self._jac = np.zeros((3, self.model.nv))
        self._ik_damping = IK_DAMPING * IK_DAMPING * np.eye(3)
        self._every = np.ones(n_copies, dtype=np.bool_)
        self._active = np.ones(n_copies, dtype=np.bool_)  # the shared step's (workers hold it)
        self._reward = np.zeros(n_copies)
        self._success = np.zeros(n_copies, dtype=np.bool_)
        self._status = np.zeros(n_copies, dtype=np.int64)
        self._forces = np.zeros((n_copies, 3))
        lo, hi = info.robot.ranges[:, 0], info.robot.ranges[:, 1]
        self._lo, self._hi = lo, hi
        for i in range(n_copies):
            self._place(i, info.home)  # at the posture, wherever its tool is

    # -- perturbations --------------------------------------------------------------------
    def _set_noise(self, i: int, draw: Mapping[str, Any] | None) -> None:
        self._sigma[i] = [factor(self.cfg, draw, "joint_noise"),
                          factor(self.cfg, draw, "velocity_noise"),
                          factor(self.cfg, draw, "ft_noise")]
        self._noisy = np.flatnonzero(self._sigma.any(axis=1)).tolist()

    def set_draw(self, i: int, draw: Mapping[str, Any] | None) -> None:
        """Copy i under the perturbation ``draw`` from its next ``reset`` on: the plate's
        pose, friction, contact stiffness, command delay and sensor noise."""
        cfg, m = self.cfg, self.models[i]
        self.P[i] = pack(cfg, self.info, m, draw)
        solref, friction = contact_law(cfg, draw)
        m.pair_solref[:] = solref
        m.pair_friction[:] = friction
        self._draws[i] = draw
        self._set_noise(i, draw)

    def seed_noise(self, i: int, seed: Any) -> None:
        """Copy i's sensor-noise stream: ``numpy.random.default_rng(seed)``."""
        self._noise[i] = np.random.default_rng(seed)

    # -- starts ---------------------------------------------------------------------------
    def tool_home(self) -> np.ndarray:
        """The tool's position at the posture ``controller.posture``, world [m]."""
        d = self._ik if hasattr(self, "_ik") else mujoco.MjData(self.model)
        d.qpos[self.info.qadr] = self.info.home
        mujoco.mj_kinematics(self.model, d)
        return d.site_xpos[self.info.site].copy()

    def sample_start(self, rng: np.random.Generator) -> np.ndarray:
        """A tool start drawn uniformly from the scene's start box, world [m] (3 draws)."""
        sc = self.cfg.scene
        c = np.array([sc.start_x, sc.start_y, sc.start_z])
        h = np.array([sc.start_half_x, sc.start_half_y, sc.start_half_z])
        return c + h * (2.0 * rng.random(3) - 1.0)

    def ik(self, tool_xyz: np.ndarray) -> tuple[np.ndarray, float]:
        """Joint angles that put the tool at ``tool_xyz``: damped least squares on the tool's
        position from the posture ``controller.posture``, within the joints' ranges.
        Returns (q, the distance left [m])."""
        m, d, info = self.model, self._ik, self.info
        qadr, dofs, site, jac = info.qadr, info.dofs, info.site, self._jac
        damping = self._ik_damping
        tool = d.site_xpos[site]
        q = info.home.copy()
        err = np.zeros(3)
        for _ in range(IK_ITERATIONS):
            d.qpos[qadr] = q
            mujoco.mj_kinematics(m, d)
            err = tool_xyz - tool
            if math.sqrt(err.dot(err)) < IK_TOLERANCE:  # the norm of err, as np.linalg.norm
                break
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, jac, None, site)
            J = jac[:, dofs]  # (F-ordered: its products' rounding is that of this layout)
            step = J.T @ np.linalg.solve(J @ J.T + damping, err)
            q = np.clip(q + step, self._lo, self._hi)
        else:
            d.qpos[qadr] = q
            mujoco.mj_kinematics(m, d)
            err = tool_xyz - tool
        return q, math.sqrt(err.dot(err))

    def reset(self, i: int, tool_xyz: Any) -> None:
        """Copy i at rest with its tool at ``tool_xyz`` (world [m]), the arm posed by ``ik``;
        its carry cleared, its plate at the pose of its draw."""
        xyz = np.asarray(tool_xyz, dtype=np.float64)
        if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
            raise ValueError(f"tool_xyz = {tool_xyz!r}: must be 3 finite numbers [m]")
        q, miss = self.ik(xyz)
        if miss > IK_REACH:
            raise ConfigError(f"start ({xyz[0]:.4g}, {xyz[1]:.4g}, {xyz[2]:.4g}) m: the arm's "
                              f"tool cannot reach it ({miss * 1000:.1f} mm short); move "
                              "scene.start_x/y/z or shrink scene.start_half_x/y/z",
                              field="scene.start_x")
        R, p = self.plate(i)
        u, v, h = R.T @ (xyz - p)
        sc = self.cfg.scene
        half = 0.5 * sc.plate_size + sc.tool_radius
        in_opening = (sc.task == "plate" and abs(u - sc.opening_u) < sc.opening_half
                      and abs(v - sc.opening_v) < sc.opening_half)
        if (abs(u) < half and abs(v) < half and not in_opening
                and -sc.plate_thickness - sc.tool_radius < h < sc.tool_radius):
            raise ConfigError(f"start ({xyz[0]:.4g}, {xyz[1]:.4g}, {xyz[2]:.4g}) m: the tool "
                              f"would start inside the plate ({h * 1000:.1f} mm from its "
                              "top); move scene.start_z or the plate", field="scene.start_z")
        self._place(i, q)

    def _place(self, i: int, q: np.ndarray) -> None:
        """Copy i at rest at the arm's joint angles ``q``, its carry cleared (the latch that of
        its tool's place), its plate at the pose of its draw."""
        m, d, info = self.models[i], self.datas[i], self.info
        R, p = self.plate(i)
        mujoco.mj_resetData(m, d)
        d.mocap_pos[info.plate_mocap] = p
        d.mocap_quat[info.plate_mocap] = quat_of(R)
        d.qpos[info.qadr] = q
        mujoco.mj_forward(m, d)
        u, v, h = R.T @ (d.site_xpos[info.site] - p)
        self.C[i] = 0.0
        self.C[i, SC_LATCH] = 1.0 if sk.latch_after(self.P[i], False, u, v, h) else 0.0

    def plate(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Copy i's plate pose (R, p): its rotation (columns x, y, normal) and top centre."""
        p = self.P[i]
        return p[sk.P_R:sk.P_R + 9].reshape(3, 3).copy(), p[sk.P_PX:sk.P_PZ + 1].copy()

    # -- stepping -------------------------------------------------------------------------
    def forces_of(self, actions: Any) -> np.ndarray:
        """The tool forces (n, 3) of ``actions``: direction indices (int, (n,)), or forces
        (float, (n, 3)) whose norm is clipped to ``control.force``."""
        a = np.asarray(actions)
        if a.dtype.kind in "iu":
            if a.shape != (self.n,):
                raise ValueError(f"actions: shape {a.shape}, expected ({self.n},)")
            if a.min() < 0 or a.max() >= len(self.directions):
                raise ValueError(f"actions: direction indices must be in [0, "
                                 f"{len(self.directions)})")
            return self._direction_forces.take(a, axis=0)
        f = np.array(a, dtype=np.float64)
        if f.shape != (self.n, 3):
            raise ValueError(f"actions: shape {f.shape}, expected ({self.n}, 3) forces [N]")
        if not np.all(np.isfinite(f)):
            raise ValueError("actions: forces must be finite")
        norm = np.linalg.norm(f, axis=1)
        over = norm > self.force
        f[over] *= (self.force / norm[over])[:, None]
        return f

    def step(self, actions: Any, active: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One learning step of every copy: (reward (n,), success (n,) bool, status (n,)
        int, ``layouts.OK`` or ``BLOWN_UP``).  The arrays are reused by the next call.
        ``active`` (n,) bool: only those copies step; the others keep their state and carry
        (reward 0, no success, status OK), and their actions are not read."""
        return self.step_forces(self.forces_of(actions), active)

    def step_forces(self, forces: np.ndarray, active: np.ndarray | None = None,
                    meanwhile: Callable[[], None] | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``step`` under tool forces (n, 3) [N] that ``forces_of`` gave.  With one thread,
        one compiled call; with ``threads`` > 1, the copies are shared among the calling
        thread and ``threads`` - 1 workers (``sim.sharing``), the same result bit for bit.
        ``meanwhile`` runs on the calling thread before its own stepping (while the workers
        step, with threads); it may touch only copies not ``active``."""
        if active is None:
            active = self._every
        elif active.dtype != np.bool_ or active.shape != (self.n,):
            raise ValueError(f"active: {active.dtype} {active.shape}, expected ({self.n},) bool")
        self._forces[:] = forces
        if self.threads > 1:
            self._active[:] = active
            active = self._active  # the workers' own array
        args = (self.P, self.C, self._forces, self.A, self.info.dofs, self.info.qadr,
                self.info.home, active, self._reward, self._success, self._status)
        if self.threads == 1:
            if meanwhile is not None:
                meanwhile()
            sk.batch_step(*args)
            return self._reward, self._success, self._status
        if self._workers is None:
            self._workers = Workers(self.threads, self.n, sk.batch_serve, args)
        w = self._workers
        tag = w.next_tag()
        sharing.begin(w.ctl, tag)
        try:
            if meanwhile is not None:
                meanwhile()
        finally:
            sk.batch_step_join(*args, w.ctl, tag)
        w.check()
        return self._reward, self._success, self._status

    def close(self) -> None:
        """Stop the worker threads, if any (idempotent; stepping again restarts them)."""
        if self._workers is not None:
            self._workers.close()
            self._workers = None

    def observe(self, out: np.ndarray) -> None:
        """Every copy's observation into ``out`` (n_copies, n_obs), float64, with the sensor
        noise of its draw."""
        if out.shape != (self.n, self.n_obs) or out.dtype != np.float64:
            raise ValueError(f"out: shape {out.shape} {out.dtype}, expected "
                             f"({self.n}, {self.n_obs}) float64")
        sk.batch_observe(self.P, self.C, self.A, self.info.dofs, self.info.qadr, out)
        nj = self.n_joints
        for i in self._noisy:
            sj, sv, sf = self._sigma[i]
            rng = self._noise[i]
            if sj > 0:
                out[i, :nj] += rng.normal(0.0, sj, nj)
            if sv > 0:
                out[i, nj:2 * nj] += rng.normal(0.0, sv, nj)
            if sf > 0:
                out[i, 2 * nj + 6:2 * nj + 9] += rng.normal(0.0, sf, 3)

    # -- inspection and checkpoints -------------------------------------------------------
    def tool_position(self, i: int) -> np.ndarray:
        """Copy i's tool position, world [m]."""
        return self.datas[i].site_xpos[self.info.site].copy()

    @property
    def state_size(self) -> int:
        return mujoco.mj_stateSize(self.model, INTEGRATION) + N_SPATIAL_CARRY

    def state(self, i: int) -> np.ndarray:
        """Copy i's full state: MuJoCo's integration state, then its carry row."""
        s = np.empty(mujoco.mj_stateSize(self.model, INTEGRATION))
        mujoco.mj_getState(self.models[i], self.datas[i], s, INTEGRATION)
        return np.concatenate([s, self.C[i]])

    def set_state(self, i: int, s: Any) -> None:
        """Copy i set to a ``state`` (checked: float64, its size, finite).  The copy's draw
        (``set_draw``: its plate pose for the latch and rewards, friction, delay, noise) is
        not part of it: set the draw first."""
        a = np.asarray(s)
        if a.dtype != np.float64 or a.shape != (self.state_size,) or not np.all(np.isfinite(a)):
            raise ValueError(f"state: expected {self.state_size} finite float64, got shape "
                             f"{a.shape} {a.dtype}")
        m, d = self.models[i], self.datas[i]
        mujoco.mj_setState(m, d, a[:-N_SPATIAL_CARRY], INTEGRATION)
        mujoco.mj_forward(m, d)
        self.C[i] = a[-N_SPATIAL_CARRY:]

    def carry(self, i: int) -> dict[str, float]:
        """Copy i's carry row by name (``layouts.SPATIAL_CARRY``)."""
        return dict(zip(SPATIAL_CARRY.names, self.C[i].tolist(), strict=True))

    def frames(self, i: int) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Copy i's geoms (``model``'s, the robot's among them) for a 3-D view: (names,
        positions (g, 3), rotations (g, 3, 3)); their shapes are ``model.geom_type`` and
        ``model.geom_size``."""
        m, d, src = self.model, self._ik, self.datas[i]
        d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = src.qpos, src.mocap_pos, src.mocap_quat
        mujoco.mj_kinematics(m, d)
        names = [m.geom(g).name for g in range(m.ngeom)]
        return names, d.geom_xpos.copy(), d.geom_xmat.reshape(-1, 3, 3).copy()

    def last_forces(self, i: int) -> tuple[np.ndarray, np.ndarray, float]:
        """(the tool force applied in the last substep (3,), the contact force on the tool
        at the current state (3,), world [N], the floor's normal force of the last substep
        [N])."""
        m, d = self.models[i], self.datas[i]
        tool = self._tool_geom
        total = np.zeros(3)
        f6 = np.zeros(6)
        for k in range(d.ncon):
            con = d.contact[k]
            if tool not in (con.geom1, con.geom2):
                continue
            mujoco.mj_contactForce(m, d, k, f6)
            f = con.frame.reshape(3, 3).T @ f6[:3]  # on geom2, along the normal from geom1
            total += f if con.geom2 == tool else -f
        return (self.C[i, SC_APPLIED_X:SC_APPLIED_Z + 1].copy(), total,
                float(self.C[i, SC_FLOOR_FORCE]))
