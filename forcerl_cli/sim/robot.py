"""The robot of a spatial experiment, loaded from its MJCF (``docs/model.md``, "The 7-joint
arm (Panda)").

``scene.model`` names the robot: ``builtin:panda`` (the package's Franka Emika Panda,
``sim/assets/panda.xml``), the path of a MuJoCo model file (a relative path is taken from
``base_dir``, the experiment file's folder, else the working directory), or
``menagerie:NAME``, a MuJoCo Menagerie robot through the optional ``mujoco-menagerie``
package (which downloads it at first use).  ``scene.tool_site`` names the site that is the
tool's tip; the arm is the chain of 1-dof joints (hinge or slide) from the world to that
site's body.

What forcerl changes in a user's model: its actuators are removed (and the sensors that read
them, and the keyframes' controls), so that only forcerl's joint torques act; gravity
compensation and joint damping are set by the scene from the ``controller`` section
(``sim.spatial_scene``).  Everything else (bodies, inertials, joint ranges, armature, other
joints, includes and meshes, read by MuJoCo relative to the file's folder) is the model's.

A model file is untrusted: it must be a regular file of at most ``MAX_MODEL_BYTES``, and
MuJoCo's own parser reads it; every problem with it is one ``ConfigError`` line naming
``scene.model`` or ``scene.tool_site``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from forcerl_cli.errors import ConfigError, suggest

MAX_MODEL_BYTES = 10 * 1024 * 1024
"""the largest model file read [bytes]"""

MIN_JOINTS = 3
"""the fewest 1-dof joints on the chain to the tool site: a tool moving in 3-D needs three"""

BUILTIN = "builtin:"
MENAGERIE = "menagerie:"
MENAGERIE_INSTALL = "pip install mujoco-menagerie"

_JOINT_KINDS = {
    int(mujoco.mjtJoint.mjJNT_FREE): "free",
    int(mujoco.mjtJoint.mjJNT_BALL): "ball",
    int(mujoco.mjtJoint.mjJNT_SLIDE): "slide",
    int(mujoco.mjtJoint.mjJNT_HINGE): "hinge",
}


@dataclass(frozen=True, eq=False)  # identity: its spec and arrays do not compare
class Robot:
    """A robot loaded from its MJCF, ready for a scene to add to.

    ``spec`` is a fresh ``mujoco.MjSpec`` of the robot alone (its actuators removed): the
    scene adds to it and compiles it.  ``joints`` are the 1-dof joints on the chain from the
    world to the tool site's body, root first; ``home``, ``qpos0``, ``ranges`` and
    ``keyframes`` are given for those joints only, in that order.
    """

    spec: mujoco.MjSpec
    source: str
    """what was loaded: ``builtin:NAME``, the model file's absolute path, or
    ``menagerie:NAME (PATH)``"""
    sha256: str
    """of the model file's bytes (an included file's are MuJoCo's business)"""
    tool_site: str
    joints: tuple[str, ...]
    home: np.ndarray
    """the joints' qpos at the keyframe ``home`` if the model has one, else ``qpos0``"""
    qpos0: np.ndarray
    """the joints' reference qpos (MuJoCo's ``qpos0``)"""
    ranges: np.ndarray
    """(n_joints, 2) lower and upper limit of each joint; -inf, inf where not limited"""
    keyframes: dict[str, np.ndarray]
    """the joints' qpos at each named keyframe of the model"""

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    def posture(self, name: str) -> np.ndarray:
        """The joints' qpos at the keyframe ``name`` (``controller.posture``), else
        ``qpos0``."""
        return self.keyframes.get(name, self.qpos0)


def builtin_names() -> list[str]:
    """The robots shipped in the package (``builtin:NAME``)."""
    return sorted(p.stem for p in _assets().iterdir() if p.suffix == ".xml")


def _assets() -> Path:
    return Path(str(resources.files("forcerl_cli.sim") / "assets"))


def load_robot(model: str, tool_site: str, base_dir: Path | None = None) -> Robot:
    """The robot ``model`` (``scene.model``) with its tool at the site ``tool_site``
    (``scene.tool_site``); a relative model path is taken from ``base_dir``, else the
    working directory.  Raises ``ConfigError`` (one line) for a model that cannot be used."""
    path, source = _model_file(model, base_dir)
    data = _read_model(model, path)
    spec = _parse(model, path)
    _remove_actuators(spec)
    try:
        compiled = spec.compile()
    except ValueError as exc:
        raise _model_error(model, f"MuJoCo cannot compile it: {_one_line(exc)}") from None
    joints, adr = _chain(model, tool_site, compiled)
    ranges = np.where(compiled.jnt_limited[adr, None].astype(bool), compiled.jnt_range[adr],
                      np.array([-np.inf, np.inf]))
    qposadr = compiled.jnt_qposadr[adr]
    keyframes = {compiled.key(k).name: _frozen(compiled.key_qpos[k, qposadr])
                 for k in range(compiled.nkey) if compiled.key(k).name}
    qpos0 = _frozen(compiled.qpos0[qposadr])
    return Robot(spec=spec, source=source, sha256=hashlib.sha256(data).hexdigest(),
                 tool_site=tool_site, joints=joints, home=keyframes.get("home", qpos0),
                 qpos0=qpos0, ranges=_frozen(ranges), keyframes=keyframes)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def _model_error(model: str, why: str) -> ConfigError:
    return ConfigError(f"scene.model = {model!r}: {why}")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _model_file(model: str, base_dir: Path | None) -> tuple[Path, str]:
    """The model file ``model`` names, and the source recorded for it."""
    if model.startswith(BUILTIN):
        name = model[len(BUILTIN):]
        names = builtin_names()
        if name not in names:
            hint = suggest(model, [BUILTIN + n for n in names],
                           f"; the built-in robots: {', '.join(BUILTIN + n for n in names)}")
            raise _model_error(model, f"no such built-in robot{hint}")
        return _assets() / f"{name}.xml", model
    if model.startswith(MENAGERIE):
        path = _menagerie_file(model, model[len(MENAGERIE):])
        return path, f"{model} ({path})"
    path = Path(model).expanduser()
    if not path.is_absolute():
        path = (base_dir if base_dir is not None else Path.cwd()) / path
    return path, str(path.resolve())


def _menagerie_file(model: str, name: str) -> Path:
    """The default robot file of the MuJoCo Menagerie robot ``name``, downloaded at first
    use by the ``mujoco-menagerie`` package."""
    try:
        import mujoco_menagerie as mm
    except ImportError:
        raise _model_error(model, f"needs the mujoco-menagerie package ({MENAGERIE_INSTALL})"
                           ) from None
    try:
        robot = mm.get(name)
    except LookupError as exc:  # UnknownRobotError: the registry has no such name
        raise _model_error(model, f"MuJoCo Menagerie has no such robot: {_one_line(exc)}"
                           ) from None
    try:
        return Path(robot.xml(robot.default_model))
    except (mm.MenagerieError, OSError) as exc:  # a failed download, a bad checksum
        raise _model_error(model, f"MuJoCo Menagerie could not provide it (it downloads a "
                           f"robot at first use): {_one_line(exc)}") from None


def _read_model(model: str, path: Path) -> bytes:
    """The model file's bytes, checked: a regular file, at most ``MAX_MODEL_BYTES``."""
    try:
        if not path.is_file():
            raise _model_error(model, f"no such model file {str(path)!r}" if not path.exists()
                               else f"{str(path)!r} is not a file")
        size = path.stat().st_size
        if size > MAX_MODEL_BYTES:
            raise _model_error(model, f"the model file is {size} bytes, more than the "
                               f"{MAX_MODEL_BYTES} allowed")
        return path.read_bytes()
    except OSError as exc:
        raise _model_error(model, f"cannot read {str(path)!r}: {exc.strerror or exc}"
                           ) from None


def _parse(model: str, path: Path) -> mujoco.MjSpec:
    """The file parsed by MuJoCo (includes and meshes relative to its folder)."""
    try:
        return mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:
        raise _model_error(model, f"not a MuJoCo model: {_one_line(exc)}") from None


def _remove_actuators(spec: mujoco.MjSpec) -> None:
    """Only forcerl's joint torques act: the model's actuators go, with the sensors that
    read them and the keyframes' controls and activations."""
    for sensor in list(spec.sensors):
        if sensor.objtype == mujoco.mjtObj.mjOBJ_ACTUATOR:
            spec.delete(sensor)
    for actuator in list(spec.actuators):
        spec.delete(actuator)
    for key in spec.keys:
        key.ctrl = []
        key.act = []


def _chain(model: str, tool_site: str, m: mujoco.MjModel
           ) -> tuple[tuple[str, ...], np.ndarray]:
    """The names and ids of the joints from the world to ``tool_site``'s body, root first."""
    sites = [m.site(i).name for i in range(m.nsite)]
    if tool_site not in sites:
        listed = f"its sites: {', '.join(s for s in sites if s)}" if any(sites) else \
            "it has no sites"
        raise ConfigError(f"scene.tool_site = {tool_site!r}: not a site of {model} ({listed})"
                          f"{suggest(tool_site, [s for s in sites if s], '')}")
    chain: list[int] = []
    body = int(m.site_bodyid[sites.index(tool_site)])
    while body != 0:
        start, count = int(m.body_jntadr[body]), int(m.body_jntnum[body])
        chain[:0] = range(start, start + count)
        body = int(m.body_parentid[body])
    for j in chain:
        kind = _JOINT_KINDS.get(int(m.jnt_type[j]), str(m.jnt_type[j]))
        name = m.joint(j).name
        what = (f"joint {name!r}" if name else
                f"the unnamed joint of body {m.body(m.jnt_bodyid[j]).name!r}")
        if kind not in ("hinge", "slide"):
            raise _model_error(model, f"{what} on the chain to the tool site {tool_site!r} is "
                               f"a {kind} joint; the arm's joints must be hinge or slide joints "
                               "(1 degree of freedom each)")
        if not name:
            raise _model_error(model, f"{what} on the chain to the tool site {tool_site!r} "
                               "has no name; forcerl names the arm's joints: give it one")
    names = tuple(m.joint(j).name for j in chain)
    if len(chain) < MIN_JOINTS:
        raise _model_error(model, f"the chain from the world to the tool site {tool_site!r} "
                           f"has {len(chain)} joint(s) ({', '.join(names) or 'none'}); an arm "
                           f"needs at least {MIN_JOINTS} hinge or slide joints")
    return names, np.array(chain, dtype=np.int64)
