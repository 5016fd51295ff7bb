"""The spatial task as a MuJoCo model: the robot of ``scene.model`` (``sim.robot``) plus the
tool, the plate with its opening and recess, and the sensors (``docs/spatial.md``, "The
scene").

``build_scene(cfg, draw)`` returns the compiled ``MjModel`` and a ``SceneInfo`` (the ids,
addresses and poses the kernels need); ``scene_xml(cfg)`` the same model as MJCF text, for
``forcerl scene panda`` and MuJoCo's own viewer.  What it adds to the robot's ``MjSpec``:

- the tool: a body ``forcerl_tool`` fixed at the tool site (no joint), holding a sphere of
  ``scene.tool_radius`` centred on the site, the only robot geom that meets the scene (by
  explicit contact pairs, one per scene geom; every geom, the robot's own among them, has
  contype and conaffinity 0, so nothing else collides: a user's arm loses its
  self-collision, and MuJoCo's broad phase has nothing to do), and the site ``forcerl_ft`` of
  the wrist force/torque sensor (MuJoCo's ``force`` and ``torque`` sensors: the force the
  tool body exchanges with the link that holds it, in that site's frame);
- the plate: one mocap body ``forcerl_plate`` whose frame is the plate's top-face centre, z
  along its normal, tilted about world x then world y (R = Rx(tilt_x) Ry(tilt_y)); task
  ``plate``: four boxes around a square opening of half-width ``scene.opening_half`` at
  (opening_u, opening_v) of that frame, and below it a recess (four side walls where the
  floor lies below the plate, and the floor ``recess_depth`` below the top); task
  ``surface``: one flat box.  A mocap body lets each copy of the arm carry its own plate
  pose (``mocap_pos``/``mocap_quat`` of its data) without a second model;
- the floor's normal force: a ``touch`` sensor on the site ``forcerl_floor``, a thin box on
  the floor inset by half the tool's radius from the recess walls (the sphere's floor contact
  lies at least a radius from a wall, a wall contact at the wall), so it sums the floor's
  normal force alone; on the surface task the site covers the plate's top;
- the model the kernels step (``stepping_model``): the same scene less the robot's own geoms,
  which touch nothing, their bodies' masses and inertias kept, and integrated by MuJoCo's
  ``Euler`` where that is ``implicitfast``'s step (``euler_is_implicitfast``): the same
  dynamics bit for bit, while MuJoCo's kinematics and collision no longer place and test the
  geoms left out each substep and no velocity derivatives are computed;
- contact (the pairs): ``solref`` = (-contact_stiffness, -contact_damping), MuJoCo's direct
  form (a stiffness and damping per unit of the contact's effective mass, not N/m), friction
  ``scene.friction`` x ``friction_scale``, ``condim`` 3, elliptic cones, and the frictional
  dimensions' own light damping ``solreffriction`` (``FRICTION_DAMPING``);
- the controller's model terms: ``gravcomp`` = ``controller.gravity_compensation`` on every
  body the arm's joints move, joint damping ``controller.joint_damping`` on the arm's dofs;
  MuJoCo's timestep ``simulation.dt`` and the ``implicitfast`` integrator: joint damping
  integrated implicitly, stable at 2 ms on the light distal links however large the damping,
  without the Coriolis derivatives ``implicit`` adds; MuJoCo's automatic reset on a diverged
  state is off, so that a blow-up reaches the kernels' guard instead of a silent restart.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from forcerl_cli.config.spatial import SpatialConfig, SpatialPerturbationParams
from forcerl_cli.sim.robot import Robot, load_robot

WALL = 0.01
"""thickness of the recess walls and floor [m]"""

FRICTION_DAMPING = 3.0
"""the damping of the contacts' frictional dimensions, MuJoCo's ``solreffriction`` (-1, -this)
[1/s]: with the normal's damping there, a sliding tool hops (MuJoCo's soft friction pushes
the surfaces apart); at 3 it slides in steady contact (docs/spatial.md)"""

TOOL_MASS = 0.01
"""mass of the tool sphere [kg] (the F/T sensor sees its weight, 0.1 N)"""

TOOL_BODY, FT_SITE, FLOOR_SITE, PLATE_BODY = ("forcerl_tool", "forcerl_ft", "forcerl_floor",
                                              "forcerl_plate")
TOOL_GEOM = "forcerl_tool_tip"
SENSORS = ("forcerl_force", "forcerl_torque", "forcerl_floor_touch")


@dataclass(frozen=True)
class SceneInfo:
    """What the kernels and the face need of a built scene."""

    robot: Robot
    site: int
    """the tool site's id"""
    dofs: np.ndarray
    """(n_joints,) the arm joints' dof addresses"""
    qadr: np.ndarray
    """(n_joints,) the arm joints' qpos addresses"""
    home: np.ndarray
    """(n_joints,) the posture the null-space term holds (``controller.posture``)"""
    force_adr: int
    torque_adr: int
    touch_adr: int
    tool_geom: int
    plate_mocap: int
    R: np.ndarray
    """(3, 3) the plate's rotation: its columns the plate's x, y and normal in the world"""
    p: np.ndarray
    """(3,) the plate's top-face centre, world [m]"""
    opening: tuple[float, float]
    """the opening's centre (u, v) in the plate's frame [m]"""
    half: float
    """the opening's half-width [m]"""
    depth: float
    """the floor below the plate's top [m]"""
    goal: np.ndarray
    """(3,) where the tool's centre rests on the floor's centre (plate task) or on the plate's
    centre (surface task), world [m]"""

    @property
    def n_joints(self) -> int:
        return len(self.dofs)


def factor(cfg: SpatialConfig, draw: Mapping[str, Any] | None, name: str) -> float:
    """Perturbation factor ``name`` of ``draw``, else its fixed value, else (a range and no
    draw) its nominal value."""
    if draw is not None and name in draw:
        return float(draw[name])
    f = getattr(cfg.perturbation, name)
    if not f.ranged:
        return float(f.lo)
    return float(SpatialPerturbationParams.__dataclass_fields__[name].default[0])


def plate_pose(cfg: SpatialConfig, draw: Mapping[str, Any] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) of the plate under ``draw``: R = Rx(tilt_x) Ry(tilt_y), the tilts the scene's
    plus the draw's; p the top-face centre shifted along world x and y and then along the
    tilted normal by ``plate_offset``."""
    sc = cfg.scene
    tx = math.radians(sc.plate_tilt_x + factor(cfg, draw, "plate_tilt_x"))
    ty = math.radians(sc.plate_tilt_y + factor(cfg, draw, "plate_tilt_y"))
    cx, sx, cy, sy = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    R = rx @ ry
    p = np.array([sc.plate_x + factor(cfg, draw, "plate_shift_x"),
                  sc.plate_y + factor(cfg, draw, "plate_shift_y"), sc.plate_z])
    p = p + factor(cfg, draw, "plate_offset") * R[:, 2]
    return R, p


def contact_law(cfg: SpatialConfig, draw: Mapping[str, Any] | None = None
                ) -> tuple[list[float], list[float]]:
    """(solref, friction) of the tool's contacts under ``draw``: (-k, -b) with the stiffness
    scaled by ``stiffness_scale``, and MuJoCo's five friction coefficients with the sliding
    one ``friction`` x ``friction_scale``."""
    sc = cfg.scene
    k = sc.contact_stiffness * factor(cfg, draw, "stiffness_scale")
    mu = sc.friction * factor(cfg, draw, "friction_scale")
    return [-k, -sc.contact_damping], [mu, mu, 0.005, 0.0001, 0.0001]


def goal_of(cfg: SpatialConfig, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Where the tool's centre rests on the floor's centre (surface: on the plate's centre),
    world [m], for the plate pose (R, p)."""
    sc = cfg.scene
    if sc.task == "plate":
        return p + R @ np.array([sc.opening_u, sc.opening_v,
                                 -sc.recess_depth + sc.tool_radius])
    return p + R @ np.array([0.0, 0.0, sc.tool_radius])


def quat_of(R: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of the rotation ``R``."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def _box(body: Any, name: str, lo: tuple[float, float, float],
         hi: tuple[float, float, float], contact: dict[str, Any]) -> None:
    """A box spanning [lo, hi] in the plate's frame."""
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX,
                  pos=[0.5 * (a + b) for a, b in zip(lo, hi, strict=True)],
                  size=[0.5 * (b - a) for a, b in zip(lo, hi, strict=True)], **contact)


def _plate(spec: mujoco.MjSpec, cfg: SpatialConfig, R: np.ndarray, p: np.ndarray,
           contact: dict[str, Any]) -> None:
    """The plate's mocap body, its boxes and the floor's touch site."""
    sc = cfg.scene
    body = spec.worldbody.add_body(name=PLATE_BODY, mocap=True, pos=p.tolist(),
                                   quat=quat_of(R).tolist())
    s, t, r = 0.5 * sc.plate_size, sc.plate_thickness, sc.tool_radius
    if sc.task == "surface":
        _box(body, "plate", (-s, -s, -t), (s, s, 0.0), contact)
        body.add_site(name=FLOOR_SITE, type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0.0, 0.0, 0.0],
                      size=[s, s, 0.5 * r], rgba=[0.2, 0.8, 0.2, 0.2])
        return
    u, v, a, depth = sc.opening_u, sc.opening_v, sc.opening_half, sc.recess_depth
    _box(body, "plate_left", (-s, -s, -t), (u - a, s, 0.0), contact)
    _box(body, "plate_right", (u + a, -s, -t), (s, s, 0.0), contact)
    _box(body, "plate_front", (u - a, -s, -t), (u + a, v - a, 0.0), contact)
    _box(body, "plate_back", (u - a, v + a, -t), (u + a, s, 0.0), contact)
    below = depth > t  # side walls only where the floor lies below the plate
    w = WALL if below else 0.0
    if below:
        _box(body, "recess_left", (u - a - w, v - a - w, -depth), (u - a, v + a + w, -t), contact)
        _box(body, "recess_right", (u + a, v - a - w, -depth), (u + a + w, v + a + w, -t), contact)
        _box(body, "recess_front", (u - a, v - a - w, -depth), (u + a, v - a, -t), contact)
        _box(body, "recess_back", (u - a, v + a, -depth), (u + a, v + a + w, -t), contact)
    _box(body, "recess_floor", (u - a - w, v - a - w, -depth - WALL),
         (u + a + w, v + a + w, -depth), contact)
    inset = a - 0.5 * r
    body.add_site(name=FLOOR_SITE, type=mujoco.mjtGeom.mjGEOM_BOX, pos=[u, v, -depth],
                  size=[inset, inset, 0.5 * r], rgba=[0.2, 0.8, 0.2, 0.3])


def _moved_bodies(m: mujoco.MjModel, dofs: np.ndarray) -> list[int]:
    """Ids of the bodies the arm's joints move (the subtree of the first joint's body)."""
    root = int(m.jnt_bodyid[m.dof_jntid[dofs[0]]])
    out = []
    for b in range(1, m.nbody):
        a = b
        while a not in (0, root):
            a = int(m.body_parentid[a])
        if a == root:
            out.append(b)
    return out


def _spec(cfg: SpatialConfig, draw: Mapping[str, Any] | None
          ) -> tuple[mujoco.MjSpec, Robot, np.ndarray, np.ndarray]:
    """The scene's spec, before compilation: (spec, robot, R, p)."""
    sc, ctl, sim = cfg.scene, cfg.controller, cfg.simulation
    robot = load_robot(sc.model, sc.tool_site)
    spec = robot.spec
    plain = spec.compile()  # the robot alone: the tool site's pose in its body, the chain
    site = plain.site(robot.tool_site)
    joint_ids = [plain.joint(j).id for j in robot.joints]
    dofs = np.array([plain.jnt_dofadr[j] for j in joint_ids], dtype=np.int64)
    moved = {plain.body(b).name for b in _moved_bodies(plain, dofs)}
    for g in spec.geoms:  # only the tool touches anything (and MuJoCo skips the rest)
        g.contype, g.conaffinity = 0, 0
    for b in spec.bodies:
        if b.name in moved:
            b.gravcomp = ctl.gravity_compensation
    for name in robot.joints:
        spec.joint(name).damping = [ctl.joint_damping, 0.0, 0.0]  # linear term only
    contact = {"contype": 0, "conaffinity": 0, "rgba": [0.55, 0.6, 0.7, 1.0]}
    holder = spec.body(plain.body(int(plain.site_bodyid[site.id])).name)
    tool = holder.add_body(name=TOOL_BODY, pos=plain.site_pos[site.id].tolist(),
                           quat=plain.site_quat[site.id].tolist(),
                           gravcomp=ctl.gravity_compensation)
    tool.add_geom(name=TOOL_GEOM, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[sc.tool_radius],
                  mass=TOOL_MASS, **{**contact, "rgba": [0.9, 0.5, 0.1, 1.0]})
    tool.add_site(name=FT_SITE, size=[0.005])
    R, p = plate_pose(cfg, draw)
    before = {g.name for g in spec.geoms}
    _plate(spec, cfg, R, p, contact)
    solref, friction = contact_law(cfg, draw)
    for g in spec.geoms:
        if g.name not in before:  # the scene's: one explicit contact pair with the tool each
            spec.add_pair(geomname1=g.name, geomname2=TOOL_GEOM, condim=3, friction=friction,
                          solref=solref, solreffriction=[-1.0, -FRICTION_DAMPING])
    for name, kind, obj in ((SENSORS[0], mujoco.mjtSensor.mjSENS_FORCE, FT_SITE),
                            (SENSORS[1], mujoco.mjtSensor.mjSENS_TORQUE, FT_SITE),
                            (SENSORS[2], mujoco.mjtSensor.mjSENS_TOUCH, FLOOR_SITE)):
        spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=obj)
    spec.option.timestep = sim.dt
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    return spec, robot, R, p


def build_scene(cfg: SpatialConfig, draw: Mapping[str, Any] | None = None
                ) -> tuple[mujoco.MjModel, SceneInfo]:
    """The compiled scene of ``cfg`` under the perturbation ``draw`` and what the kernels
    need of it."""
    spec, robot, R, p = _spec(cfg, draw)
    m = spec.compile()
    sc = cfg.scene
    adr = [m.joint(j).id for j in robot.joints]
    info = SceneInfo(
        robot=robot, site=m.site(robot.tool_site).id,
        dofs=np.array(m.jnt_dofadr[adr], dtype=np.int64),
        qadr=np.array(m.jnt_qposadr[adr], dtype=np.int64),
        home=np.array(robot.posture(cfg.controller.posture), dtype=np.float64),
        force_adr=int(m.sensor_adr[m.sensor(SENSORS[0]).id]),
        torque_adr=int(m.sensor_adr[m.sensor(SENSORS[1]).id]),
        touch_adr=int(m.sensor_adr[m.sensor(SENSORS[2]).id]),
        tool_geom=m.geom(TOOL_GEOM).id,
        plate_mocap=int(m.body_mocapid[m.body(PLATE_BODY).id]),
        R=R, p=p, opening=(sc.opening_u, sc.opening_v), half=sc.opening_half,
        depth=sc.recess_depth if sc.task == "plate" else 0.0, goal=goal_of(cfg, R, p))
    return m, info


def euler_is_implicitfast(m: mujoco.MjModel) -> bool:
    """MuJoCo's ``Euler`` integrates the dofs' damping implicitly, (M + dt B) qacc = force: when
    that damping (some of it positive) is the model's only velocity-dependent force (no
    actuators, tendon damping, fluid or flex, no free joint), it is ``implicitfast``'s own
    step, (M - dt dforce/dqvel) qacc = force, bit for bit, and cheaper (no derivatives)."""
    return bool(m.nu == 0 and m.nflex == 0 and m.opt.density == 0 and m.opt.viscosity == 0
                and not m.tendon_damping.any() and not m.dof_dampingpoly.any()
                and (m.dof_damping > 0).any()
                and not (m.jnt_type == mujoco.mjtJoint.mjJNT_FREE).any()
                and not m.opt.disableflags & (mujoco.mjtDisableBit.mjDSBL_EULERDAMP
                                              | mujoco.mjtDisableBit.mjDSBL_DAMPER))


def stepping_model(cfg: SpatialConfig, full: mujoco.MjModel,
                   draw: Mapping[str, Any] | None = None) -> mujoco.MjModel:
    """The scene as the kernels step it: ``full`` (``build_scene(cfg, draw)``'s model) less
    the geoms that touch nothing (the robot's own: all but the tool and the scene's), every
    body's mass, centre of mass and inertia fixed at ``full``'s, so that its dynamics, sensors
    and contacts are ``full``'s bit for bit while MuJoCo's kinematics and collision skip the
    geoms left out.  Its bodies, joints, sites, sensors and pairs are ``full``'s, in the same
    order; its geom ids are not."""
    spec, _, _, _ = _spec(cfg, draw)
    paired = {full.geom(int(g)).name for g in (*full.pair_geom1, *full.pair_geom2)}
    for b in spec.bodies:
        if b.name == "world":
            continue
        fb = full.body(b.name)
        b.explicitinertial = True
        b.mass, b.ipos, b.iquat = float(fb.mass[0]), fb.ipos.tolist(), fb.iquat.tolist()
        b.inertia, b.fullinertia = fb.inertia.tolist(), [math.nan] * 6
    for g in list(spec.geoms):
        if g.name not in paired:
            spec.delete(g)
    spec.stat.extent, spec.stat.center = full.stat.extent, full.stat.center.tolist()
    m = spec.compile()
    if euler_is_implicitfast(m):
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    same = (m.nbody, m.njnt, m.nsite, m.nsensordata, m.npair, m.nq, m.nv) == (
        full.nbody, full.njnt, full.nsite, full.nsensordata, full.npair, full.nq, full.nv)
    if not same or not np.array_equal(m.body_mass, full.body_mass):
        raise RuntimeError("the stepping model's bodies are not the scene's")  # a bug, not a user's
    return m


def scene_xml(cfg: SpatialConfig, draw: Mapping[str, Any] | None = None) -> str:
    """The scene of ``cfg`` as MJCF text (``forcerl scene``)."""
    spec, _, _, _ = _spec(cfg, draw)
    spec.compile()
    return spec.to_xml()
