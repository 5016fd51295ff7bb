"""Rerun in 3-D: a spatial (MuJoCo) scene, the arm moving in it, its forces and curves.

Given a compiled ``MjModel`` (the spatial scene, or any model) and per-sample states, the
recording shows each geom of the model as a static shape under its body's entity and moves
the bodies with their world poses, recomputed from ``qpos`` by ``mj_kinematics``; the
shapes' sizes, colours and placements are the model's own (``geom_size``, ``geom_rgba``,
``geom_pos``, ``geom_quat``), so a user's own arm shows as its MJCF says.

Entities (timelines ``step`` = global sample number, ``sim_time`` = simulated seconds, the
episodes laid one after another):

==============================  ======================================================
/world/bodies/BODY              the body's pose (``Transform3D``, world frame), per sample
/world/bodies/BODY/GEOM         its geoms: capsule -> Capsules3D, box -> Boxes3D, sphere and
                                ellipsoid -> Ellipsoids3D, cylinder -> Cylinders3D, mesh ->
                                Mesh3D, plane -> a thin box (static, in the body's frame)
/world/force/command            the commanded tool force, an arrow at the tool
/world/force/contact            the contact force on the tool, an arrow at the tool
/world/eval/run_NNN/path        the tool's path in episode NNN
/spatial/height/run_NNN         tool height above the plate's top along its normal [m]
/spatial/floor_force/run_NNN    the recess floor's normal force [N]
/spatial/force/run_NNN          |commanded force|, |contact force| [N]
/spatial/reward/run_NNN         reward of each learning step
/spatial/success/run_NNN        latch and success (0/1)
/log                            one line at each episode's start and end
==============================  ======================================================

The geoms drawn are those MuJoCo's viewer shows by default, groups 0 to 2 (a model's
collision-only copies usually sit in group 3); a visible geom of a type Rerun has no shape
for (hfield, sdf) is counted in ``Shapes.undrawn`` and said.  The world body and the bodies
welded to it (the arm's base) get their pose once, static; the plate, a mocap body, moves
with each episode's pose.  Everything per sample goes in bulk with ``send_columns``, one
call per entity per episode (or per chunk of a paced episode).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

BODIES = "/world/bodies"
FORCE_SCALE = 0.01
"""drawn arrow length per newton [m/N] (a 10 N force is a 0.1 m arrow)"""


# -- the model's shapes ------------------------------------------------------------------------
def _part(name: str, fallback: str) -> str:
    """An entity path part from a MuJoCo name (letters, digits, ``_`` and ``-``)."""
    clean = re.sub(r"[^A-Za-z0-9_-]", "_", name)
    return clean or fallback


@dataclass(frozen=True)
class Shapes:
    """Where each body and geom of a model goes: ``body_paths[b]`` for body ``b``,
    ``geom_paths[g]`` for geom ``g`` (``None``: not drawn) and ``moving`` (the bodies whose
    pose changes with ``qpos`` or the mocap pose)."""

    body_paths: tuple[str, ...]
    geom_paths: tuple[str | None, ...]
    moving: tuple[int, ...]
    kinds: dict[str, int]
    """geoms drawn per kind (capsule, box, ...)"""
    undrawn: dict[str, int]
    """visible geoms (groups 0-2) not drawn, per MuJoCo type name"""


_KINDS = {0: "plane", 2: "sphere", 3: "capsule", 4: "ellipsoid", 5: "cylinder", 6: "box",
          7: "mesh"}
"""mjtGeom codes drawn (MuJoCo's mjGEOM_* numbers; hfield, sdf and the rest are not)"""
VISIBLE_GROUPS = 3
"""geom groups below this are drawn (MuJoCo's viewer shows groups 0, 1 and 2 by default)"""


def shapes(model: Any) -> Shapes:
    """The entity of every body and geom of ``model``, unique, and the moving bodies."""
    import mujoco

    used: set[str] = set()

    def unique(base: str) -> str:
        path, k = base, 1
        while path in used:
            k += 1
            path = f"{base}_{k}"
        used.add(path)
        return path

    bodies = []
    for b in range(model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or ""
        bodies.append(unique(f"{BODIES}/{_part(name, f'body_{b}')}"))
    geoms: list[str | None] = []
    kinds: dict[str, int] = {}
    undrawn: dict[str, int] = {}
    for g in range(model.ngeom):
        kind = _KINDS.get(int(model.geom_type[g]))
        if kind is None or model.geom_group[g] >= VISIBLE_GROUPS:
            geoms.append(None)
            if model.geom_group[g] < VISIBLE_GROUPS:
                t = mujoco.mjtGeom(int(model.geom_type[g])).name.removeprefix("mjGEOM_")
                undrawn[t.lower()] = undrawn.get(t.lower(), 0) + 1
            continue
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        geoms.append(unique(f"{bodies[model.geom_bodyid[g]]}/{_part(name, f'geom_{g}')}"))
        kinds[kind] = kinds.get(kind, 0) + 1
    moving = tuple(b for b in range(1, model.nbody)
                   if model.body_weldid[b] != 0 or model.body_mocapid[b] >= 0)
    return Shapes(tuple(bodies), tuple(geoms), moving, kinds, undrawn)


def xyzw(wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo's quaternions (w, x, y, z) as Rerun's (x, y, z, w), shape (..., 4)."""
    q = np.asarray(wxyz, dtype=np.float64)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def _rotate(wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` rotated by the unit quaternion ``wxyz``."""
    w, u = wxyz[0], wxyz[1:]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def _rgba(model: Any, g: int) -> list[int]:
    return [int(round(255 * min(1.0, max(0.0, c)))) for c in model.geom_rgba[g]]


def geom_archetype(model: Any, g: int) -> Any:
    """The Rerun archetype of geom ``g`` in its body's frame (``None`` if not drawn)."""
    import rerun as rr

    kind = _KINDS.get(int(model.geom_type[g]))
    size, pos, quat = model.geom_size[g], model.geom_pos[g], model.geom_quat[g]
    color = [_rgba(model, g)]
    q = [xyzw(quat)]
    if kind == "capsule":  # MuJoCo: centre, half-length along z; Rerun: from an end cap
        r, half = float(size[0]), float(size[1])
        end = pos - _rotate(quat, np.array([0.0, 0.0, half]))
        return rr.Capsules3D(lengths=[2 * half], radii=[r], translations=[end],
                             quaternions=q, colors=color, fill_mode="solid")
    if kind == "box":
        return rr.Boxes3D(half_sizes=[size], centers=[pos], quaternions=q, colors=color,
                          fill_mode="solid")
    if kind in ("sphere", "ellipsoid"):
        half = [size[0]] * 3 if kind == "sphere" else size
        return rr.Ellipsoids3D(half_sizes=[half], centers=[pos], quaternions=q, colors=color,
                               fill_mode="solid")
    if kind == "cylinder":
        return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], centers=[pos],
                              quaternions=q, colors=color, fill_mode="solid")
    if kind == "plane":  # infinite planes (size 0) drawn 1 m x 1 m
        half = [size[0] or 1.0, size[1] or 1.0, 1e-4]
        return rr.Boxes3D(half_sizes=[half], centers=[pos], quaternions=q, colors=color,
                          fill_mode="solid")
    if kind == "mesh":
        m = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        f0, nf = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
        verts = np.array([_rotate(quat, v) for v in model.mesh_vert[v0:v0 + nv]]) + pos
        return rr.Mesh3D(vertex_positions=verts, triangle_indices=model.mesh_face[f0:f0 + nf],
                         albedo_factor=color[0])
    return None


def log_model(rec: Any, model: Any) -> Shapes:
    """Every drawable geom as a static shape under its body's entity, the poses of the
    bodies that never move (static too) and the views' styles."""
    import mujoco
    import rerun as rr

    sh = shapes(model)
    for g, path in enumerate(sh.geom_paths):
        if path is not None:
            rec.log(path, geom_archetype(model, g), static=True)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    for b in range(model.nbody):
        if b not in sh.moving:
            rec.log(sh.body_paths[b], rr.Transform3D(translation=data.xpos[b],
                                                     quaternion=xyzw(data.xquat[b])),
                    static=True)
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for name, color in (("command", [255, 140, 0]), ("contact", [0, 200, 255])):
        rec.log(f"/world/force/{name}", rr.Arrows3D.from_fields(radii=0.004, colors=[color]),
                static=True)
    return sh


# -- poses ---------------------------------------------------------------------------------------
def body_poses(model: Any, qpos: np.ndarray, mocap_pos: np.ndarray | None = None,
               mocap_quat: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World positions (n, nbody, 3) and quaternions (n, nbody, 4, w first) of every body
    for each row of ``qpos`` (n, nq), by ``mj_kinematics`` (the mocap bodies at
    ``mocap_pos``/``mocap_quat``, (nmocap, 3)/(nmocap, 4), else at the model's)."""
    import mujoco

    qpos = np.asarray(qpos, dtype=np.float64).reshape(-1, model.nq)
    data = mujoco.MjData(model)
    if mocap_pos is not None:
        data.mocap_pos[:] = mocap_pos
    if mocap_quat is not None:
        data.mocap_quat[:] = mocap_quat
    xpos = np.empty((len(qpos), model.nbody, 3))
    xquat = np.empty((len(qpos), model.nbody, 4))
    for k, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        xpos[k], xquat[k] = data.xpos, data.xquat
    return xpos, xquat


def index(step: np.ndarray, sim_time: np.ndarray) -> list[Any]:
    import rerun as rr

    return [rr.TimeColumn("step", sequence=np.asarray(step, np.int64)),
            rr.TimeColumn("sim_time", duration=np.asarray(sim_time, np.float64))]


def log_poses(rec: Any, model: Any, sh: Shapes, idx: list[Any], qpos: np.ndarray,
              mocap: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """The moving bodies' transforms at each row of ``qpos``, one call per body."""
    import rerun as rr

    xpos, xquat = body_poses(model, qpos, *(mocap or (None, None)))
    for b in sh.moving:
        rec.send_columns(sh.body_paths[b], indexes=idx,
                         columns=rr.Transform3D.columns(translation=xpos[:, b],
                                                        quaternion=xyzw(xquat[:, b])))


def log_forces(rec: Any, idx: list[Any], tool: np.ndarray, command: np.ndarray,
               contact: np.ndarray, scale: float = FORCE_SCALE) -> None:
    """The commanded force and the contact force on the tool as arrows at the tool,
    ``scale`` metres per newton."""
    import rerun as rr

    for name, f in (("command", command), ("contact", contact)):
        rec.send_columns(f"/world/force/{name}", indexes=idx,
                         columns=rr.Arrows3D.columns(origins=tool, vectors=scale * f))


# -- the scene's plate ---------------------------------------------------------------------------
def plate_height(tool: np.ndarray, plate_p: np.ndarray | None, plate_R: np.ndarray | None
                 ) -> np.ndarray:
    """The tool's height above the plate's top along the plate's normal [m] (negative: below
    the top, in the opening); the world z when the plate's pose is not known."""
    tool = np.asarray(tool, dtype=np.float64).reshape(-1, 3)
    if plate_p is None or plate_R is None:
        return tool[:, 2].copy()
    normal = np.asarray(plate_R, dtype=np.float64).reshape(3, 3)[:, 2]
    return (tool - np.asarray(plate_p, dtype=np.float64)) @ normal


# -- an episode ----------------------------------------------------------------------------------
def log_episode(rec: Any, model: Any, sh: Shapes, ep: Any, name: str, step0: int, t0: float,
                plate_mocap: int = -1, rows: slice = slice(None), path: bool = True) -> int:
    """Samples ``rows`` of one episode (an ``io.spatial_trace.SpatialEpisode``) on timelines
    that start at ``step0`` and ``t0`` [s]: the bodies' poses (the plate, mocap body
    ``plate_mocap``, at the episode's pose), the force arrows, the curves and, with
    ``path``, the tool's path so far; returns the samples logged."""
    import rerun as rr

    cols = {k: np.asarray(v)[rows] for k, v in ep.columns.items()}
    n = len(cols["t"])
    if n == 0:
        return 0
    first = range(len(ep))[rows].start
    step = step0 + first + np.arange(n, dtype=np.int64)
    t = t0 + np.asarray(cols["t"], np.float64)
    idx = index(step, t)
    tool = np.stack([cols["tool_x"], cols["tool_y"], cols["tool_z"]], axis=1)
    command = np.stack([cols["cmd_x"], cols["cmd_y"], cols["cmd_z"]], axis=1)
    contact = np.stack([cols["contact_x"], cols["contact_y"], cols["contact_z"]], axis=1)
    mocap = None
    if plate_mocap >= 0:
        pos, quat = mocap_defaults(model)
        pos[plate_mocap], quat[plate_mocap] = ep.plate[:3], ep.plate[3:]
        mocap = (pos, quat)
    log_poses(rec, model, sh, idx, ep.qpos[rows], mocap)
    log_forces(rec, idx, tool, command, contact)
    R = quat_matrix(ep.plate[3:])
    height = plate_height(tool, ep.plate[:3], R)
    forces = np.stack([np.linalg.norm(command, axis=1), np.linalg.norm(contact, axis=1)], 1)
    flags = np.stack([np.asarray(cols["latch"], np.float64),
                      np.asarray(cols["success"], np.float64)], axis=1)
    for entity, values in (("height", height), ("floor_force", cols["floor_force"]),
                           ("force", forces), ("reward", cols["reward"]),
                           ("success", flags)):
        rec.send_columns(f"/spatial/{entity}/{name}", indexes=idx,
                         columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)))
    if path:
        upto = np.stack([ep.columns[f"tool_{a}"][:first + n] for a in "xyz"], axis=1)
        rec.set_time("step", sequence=int(step[-1]))
        rec.set_time("sim_time", duration=float(t[-1]))
        rec.log(f"/world/eval/{name}/path",
                rr.LineStrips3D([upto], radii=0.002, colors=[0, 200, 255]))
    return n


def mocap_defaults(model: Any) -> tuple[np.ndarray, np.ndarray]:
    """The mocap bodies' poses in the model, (nmocap, 3) and (nmocap, 4), by mocap id."""
    pos, quat = np.zeros((model.nmocap, 3)), np.zeros((model.nmocap, 4))
    for b in range(model.nbody):
        k = int(model.body_mocapid[b])
        if k >= 0:
            pos[k], quat[k] = model.body_pos[b], model.body_quat[b]
    return pos, quat


def quat_matrix(wxyz: np.ndarray) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w first)."""
    import mujoco

    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(wxyz, dtype=np.float64))
    return m.reshape(3, 3)


def log_styles(rec: Any, name: str) -> None:
    """Series names of an episode's multi-line curves, static."""
    import rerun as rr

    rec.log(f"/spatial/force/{name}", rr.SeriesLines(names=["command", "contact"],
                                                     colors=[[255, 140, 0], [0, 200, 255]]),
            static=True)
    rec.log(f"/spatial/success/{name}", rr.SeriesLines(names=["latch", "success"],
                                                       colors=[[180, 180, 180], [0, 200, 0]]),
            static=True)


def text(rec: Any, step: int, sim_time: float, line: str) -> None:
    import rerun as rr

    rec.set_time("step", sequence=int(step))
    rec.set_time("sim_time", duration=float(sim_time))
    rec.log("/log", rr.TextLog(line))


# -- blueprint -----------------------------------------------------------------------------------
EYE_OFFSET = (0.55, -0.75, 0.4)
"""where the 3-D view's camera starts, from the plate's top centre [m] (in front of the arm,
to its right, above)"""


def layout(cfg: Any) -> Any:
    """``blueprint`` with the camera on the experiment's plate."""
    sc = cfg.scene
    return blueprint((sc.plate_x, sc.plate_y, sc.plate_z))


def blueprint(target: Any = None) -> Any:
    """The 3-D view of the scene beside the curves and the log; its camera looks at
    ``target`` (world [m], the plate's top centre; None: the scene's centre)."""
    import rerun.blueprint as rrb

    eye = None
    if target is not None:
        look = np.asarray(target, dtype=np.float64)
        eye = rrb.EyeControls3D(position=look + np.array(EYE_OFFSET), look_target=look,
                                eye_up=[0.0, 0.0, 1.0])
    world = rrb.Vertical(
        rrb.Spatial3DView(origin="/world", name="Arm and plate (3-D)", eye_controls=eye,
                          background=[48, 52, 60]),  # light links stand out on it
        rrb.TextLogView(origin="/log", name="Log"), row_shares=[4, 1])
    curves = rrb.Vertical(
        rrb.TimeSeriesView(origin="/spatial/height", name="Tool height above the plate [m]"),
        rrb.TimeSeriesView(origin="/spatial/floor_force", name="Floor force [N]"),
        rrb.TimeSeriesView(origin="/spatial/force", name="Commanded and contact force [N]"),
        rrb.TimeSeriesView(origin="/spatial/reward", name="Reward per step"),
        rrb.TimeSeriesView(origin="/spatial/success", name="Latch and success",
                           axis_y=rrb.ScalarAxis(range=(-0.05, 1.05))))
    return rrb.Blueprint(rrb.Horizontal(world, curves, column_shares=[3, 2]),
                         rrb.TimePanel(timeline="sim_time"),
                         rrb.SelectionPanel(state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"), collapse_panels=False)


# -- the scene, a replay -------------------------------------------------------------------------
def log_opening(rec: Any, model: Any, sh: Shapes, info: Any, task: str) -> None:
    """The opening and its recess as a wire box under the plate's body (plate task), in the
    plate's frame: its footprint (the opening's half-width) down to the floor."""
    import rerun as rr

    if task != "plate":
        return
    body = next(b for b in range(model.nbody) if model.body_mocapid[b] == info.plate_mocap)
    u, v = info.opening
    rec.log(f"{sh.body_paths[body]}/opening",
            rr.Boxes3D(half_sizes=[[info.half, info.half, info.depth / 2]],
                       centers=[[u, v, -info.depth / 2]], colors=[[255, 220, 0]],
                       radii=0.0015, fill_mode="majorwireframe"), static=True)


def trace_config(trace: Any) -> Any:
    """The spatial experiment a spatial trace was written under (its ``forcerl.config``)."""
    from forcerl_cli import safe_yaml
    from forcerl_cli.config.spatial import SpatialConfig
    from forcerl_cli.errors import ConfigError, TraceError

    try:
        text_ = trace.metadata["forcerl.config"]["_yaml"]
    except KeyError:
        raise TraceError(f"{trace.path}: the trace holds no experiment config") from None
    try:
        return SpatialConfig.from_mapping(safe_yaml.loads(text_, f"{trace.path} (config)"),
                                          source=str(trace.path))
    except ConfigError as exc:
        raise TraceError(f"{trace.path}: its experiment config is not valid here: "
                         f"{exc.problems[0]}") from None


class EpisodeViews:
    """Spatial episodes into a recording one after another: the scene once, then each
    episode (``show``) on timelines that run on from the last; ``speed`` > 0 paces each at
    that many times real time, in chunks of ``chunk_s`` simulated seconds."""

    def __init__(self, rec: Any, cfg: Any, model: Any, info: Any, speed: float = 0.0,
                 chunk_s: float = 0.25, sleep: Any = None, clock: Any = None,
                 say: Any = None):
        import time

        self.rec, self.cfg, self.model, self.info = rec, cfg, model, info
        self.speed, self.chunk_s = speed, chunk_s
        self.sleep, self.clock = sleep or time.sleep, clock or time.monotonic
        self.sh = log_model(rec, model)
        if self.sh.undrawn and say is not None:
            what = ", ".join(f"{n} {k}" for k, n in sorted(self.sh.undrawn.items()))
            say(f"not drawn in 3-D: {what} geom(s) of the model (Rerun has no such shape)")
        log_opening(rec, model, self.sh, info, cfg.scene.task)
        self.step0, self.t0, self.shown = 0, 0.0, 0

    def show(self, ep: Any, outcome: str = "") -> int:
        """One episode (``io.spatial_trace.SpatialEpisode``); returns its samples."""
        name = f"run_{self.shown:03d}"
        log_styles(self.rec, name)
        s = ep.start
        text(self.rec, self.step0, self.t0, f"{name}: {ep.policy}, start {ep.index}, tool at "
             f"({s[0]:.3f}, {s[1]:.3f}, {s[2]:.3f}) m")
        n = len(ep)
        step_s = self.cfg.simulation.step_duration
        chunk = max(1, round(self.chunk_s / step_s)) if self.speed > 0 else max(1, n)
        began = self.clock()
        for lo in range(0, n, chunk):
            hi = min(n, lo + chunk)
            if self.speed > 0:  # shown when its simulated time has come
                self.sleep(max(0.0, began + float(ep.columns["t"][hi - 1]) / self.speed
                               - self.clock()))
            log_episode(self.rec, self.model, self.sh, ep, name, self.step0, self.t0,
                        self.info.plate_mocap, slice(lo, hi))
        if n:
            end = self.t0 + float(ep.columns["t"][-1])
            what = outcome or (f"success at {ep.success_time:.2f} s" if ep.success
                               else "no success")
            text(self.rec, self.step0 + n - 1, end, f"{name}: {what}, peak floor force "
                 f"{float(np.max(ep.columns['floor_force'])):.1f} N")
            self.t0 = end + step_s
        self.step0 += n
        self.shown += 1
        return n


def replay(trace: Any, rec: Any, say: Any = None) -> dict[str, int]:
    """A spatial trace (``mcap_reader.Trace`` of kind ``spatial``) into ``rec``: the scene
    rebuilt from the trace's config and draw, each episode's poses recomputed from its
    ``qpos``; ``say`` is told when the robot's model file has changed since the trace was
    written; returns the counts logged."""
    from forcerl_cli.errors import TraceError
    from forcerl_cli.io.spatial_trace import draw_of, read_episodes
    from forcerl_cli.sim.spatial_scene import build_scene

    cfg = trace_config(trace)
    episodes = read_episodes(trace)
    model, info = build_scene(cfg, draw_of(trace))
    md = trace.metadata.get("forcerl.run", {})
    if (str(model.nq), str(model.nv)) != (md.get("nq"), md.get("nv")):
        raise TraceError(f"{trace.path}: the trace's model has nq = {md.get('nq')}, nv = "
                         f"{md.get('nv')}; the scene built from its config has nq = "
                         f"{model.nq}, nv = {model.nv} (the robot's file changed?)")
    was = md.get("robot_sha256", "")
    if was and was != info.robot.sha256 and say is not None:
        say(f"{trace.path}: the robot's model ({info.robot.source}) has changed since the "
            "trace was written; the poses are those of today's model")
    views = EpisodeViews(rec, cfg, model, info, say=say)
    samples = sum(views.show(ep) for ep in episodes)
    return {"episodes": len(episodes), "samples": samples}
