"""The robot of a spatial experiment from its MJCF (docs/model.md, "The 7-joint arm
(Panda)"): the built-in Panda carries the cited inertials and Franka's published kinematics,
a user's own arm loads from an experiment's folder, forcerl's torques are the only ones that
act, and every unusable model is one ConfigError line naming scene.model or
scene.tool_site."""

import sys
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="the spatial task needs the extra: "
                             "pip install -e '.[mujoco]'")

from clirun import invoke  # noqa: E402

from forcerl_cli.errors import ConfigError  # noqa: E402
from forcerl_cli.sim import robot as robot_module  # noqa: E402
from forcerl_cli.sim.robot import load_robot  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

PANDA_INERTIALS = {
    # body: (mass [kg], centre of mass in the body frame [m],
    #        fullinertia Ixx Iyy Izz Ixy Ixz Iyz about it [kg m^2])
    "link0": (0.629769, (-0.041018, -0.00014, 0.049974),
              (0.00315, 0.00388, 0.004285, 8.2904e-7, 0.00015, 8.2299e-6)),
    "link1": (4.970684, (0.003875, 0.002081, -0.04762),
              (0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169)),
    "link2": (0.646926, (-0.003141, -0.02872, 0.003495),
              (0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704)),
    "link3": (3.228604, (0.027518, 0.039252, -0.066502),
              (0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805)),
    "link4": (3.587895, (-0.05317, 0.104419, 0.027454),
              (0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641)),
    "link5": (1.225946, (-0.011953, 0.041065, -0.038437),
              (0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229)),
    "link6": (1.666555, (0.060149, -0.014117, -0.010517),
              (0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341)),
    "link7": (0.735522, (0.010517, -0.004252, 0.061597),
              (0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741)),
}
"""MuJoCo Menagerie, franka_emika_panda/panda_nohand.xml"""

PANDA_RANGES = [(-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698),
                (-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973)]
"""the joint limits [rad] (the same source, Franka's published limits)"""

PANDA_DH = [(0.0, 0.333, 0.0), (0.0, 0.0, -np.pi / 2), (0.0, 0.316, np.pi / 2),
            (0.0825, 0.0, np.pi / 2), (-0.0825, 0.384, -np.pi / 2), (0.0, 0.0, np.pi / 2),
            (0.088, 0.0, np.pi / 2)]
"""Franka's modified (Craig) Denavit-Hartenberg table: a [m], d [m], alpha [rad] per joint"""

FLANGE_D = 0.107
"""the flange's offset along joint 7's axis [m]"""

TOOL_BEYOND_FLANGE = 0.1
"""the tool tip's offset beyond the flange along its z [m]"""


def _rot_x(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def _rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def _shift(x=0.0, z=0.0):
    t = np.eye(4)
    t[0, 3], t[2, 3] = x, z
    return t


def flange_pose(q):
    """The flange's pose (4x4) from the DH table: each row RotX(alpha) TransX(a) RotZ(q)
    TransZ(d), then the flange TransZ(0.107)."""
    t = np.eye(4)
    for (a, d, alpha), qi in zip(PANDA_DH, q, strict=True):
        t = t @ _rot_x(alpha) @ _shift(x=a) @ _rot_z(qi) @ _shift(z=d)
    return t @ _shift(z=FLANGE_D)


@pytest.fixture(scope="module")
def panda():
    return load_robot("builtin:panda", "tool")


def test_the_builtin_panda_is_seven_hinges_without_actuators(panda):
    assert panda.joints == tuple(f"joint{i}" for i in range(1, 8))
    assert panda.n_joints == 7 and panda.tool_site == "tool"
    m = panda.spec.compile()
    assert m.nu == 0, "forcerl applies the joint torques itself"
    assert all(m.jnt_type[m.joint(n).id] == mujoco.mjtJoint.mjJNT_HINGE for n in panda.joints)
    assert {"tool", "flange"} <= {m.site(i).name for i in range(m.nsite)}
    np.testing.assert_array_equal(panda.ranges, PANDA_RANGES)
    assert np.all(panda.home >= panda.ranges[:, 0]) and np.all(panda.home <= panda.ranges[:, 1])
    np.testing.assert_array_equal(panda.home, [0, 0, 0, -1.57079, 0, 1.57079, -0.7853])
    assert len(panda.sha256) == 64 and panda.source == "builtin:panda"


def test_the_builtin_panda_carries_the_cited_inertials(panda):
    m = panda.spec.compile()
    for body, (mass, com, (ixx, iyy, izz, ixy, ixz, iyz)) in PANDA_INERTIALS.items():
        b = m.body(body)
        assert b.mass[0] == pytest.approx(mass, rel=1e-12), body
        np.testing.assert_allclose(b.ipos, com, atol=1e-12, err_msg=body)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, b.iquat)
        rot = rot.reshape(3, 3)
        full = rot @ np.diag(b.inertia) @ rot.T  # MuJoCo keeps the principal axes
        cited = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        np.testing.assert_allclose(full, cited, atol=1e-9, err_msg=body)
    assert sum(v[0] for v in PANDA_INERTIALS.values()) == pytest.approx(
        m.body_subtreemass[m.body("link0").id], rel=1e-12)


def test_the_tool_is_where_frankas_kinematics_put_the_flange(panda):
    """The flange from the DH table is MuJoCo's flange site, position and orientation, at
    home and at random joint angles; the tool is 0.1 m beyond it along its z."""
    m = panda.spec.compile()
    d = mujoco.MjData(m)
    rng = np.random.default_rng(7)
    poses = [panda.home] + [rng.uniform(panda.ranges[:, 0], panda.ranges[:, 1])
                            for _ in range(20)]
    for q in poses:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        t = flange_pose(q)
        np.testing.assert_allclose(d.site("flange").xpos, t[:3, 3], atol=1e-12)
        np.testing.assert_allclose(d.site("flange").xmat.reshape(3, 3), t[:3, :3], atol=1e-12)
        np.testing.assert_allclose(d.site("tool").xpos,
                                   t[:3, 3] + TOOL_BEYOND_FLANGE * t[:3, 2], atol=1e-12)
    d.qpos[:] = panda.home
    mujoco.mj_kinematics(m, d)
    # at home the flange points straight down, 0.5545 m out and 0.6245 m up
    np.testing.assert_allclose(d.site("flange").xpos, [0.5545, 0, 0.6245], atol=1e-4)


def test_the_links_never_touch_each_other(panda):
    m = panda.spec.compile()
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    for _ in range(50):
        d.qpos[:] = rng.uniform(panda.ranges[:, 0], panda.ranges[:, 1])
        mujoco.mj_forward(m, d)
        assert d.ncon == 0


def test_the_user_arm_example_loads_and_reaches_the_plate():
    arm = ROOT / "experiments" / "arms" / "three_joint_arm.xml"
    r = load_robot("arms/three_joint_arm.xml", "tip", base_dir=ROOT / "experiments")
    assert r.joints == ("base_yaw", "shoulder_pitch", "elbow_pitch")
    assert r.source == str(arm) and r.spec.compile().nu == 0
    from forcerl_cli.config import load_experiment
    cfg = load_experiment(ROOT / "experiments" / "my-arm.yaml")
    assert Path(cfg.scene.model) == arm and cfg.scene.tool_site == "tip"
    # every corner of the start box and the recess floor lie within the arm's reach
    m = r.spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    shoulder = d.xpos[m.body("upper_arm").id]
    s = cfg.scene
    corners = [(s.start_x + i * s.start_half_x, s.start_y + j * s.start_half_y,
                s.start_z + k * s.start_half_z) for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]
    floor = (s.plate_x + s.opening_u, s.plate_y + s.opening_v, s.plate_z - s.recess_depth)
    reach = 0.40 + 0.40
    for p in [*corners, floor]:
        assert 0.1 < np.linalg.norm(np.subtract(p, shoulder)) < reach - 0.1, p


ARM = """<mujoco><compiler angle="radian"/><worldbody>{bodies}</worldbody>{tail}</mujoco>"""
HINGES = """<body name="a"><joint name="j1" axis="0 0 1"/><geom size="0.02"/>
<body name="b" pos="0 0 0.1"><joint name="j2" axis="0 1 0"/><geom size="0.02"/>
<body name="c" pos="0 0 0.3"><joint name="j3" axis="0 1 0" range="-1 1"/><geom size="0.02"/>
<site name="tip" pos="0 0 0.3"/></body></body></body>"""


def _arm(tmp_path, bodies=HINGES, tail="", name="arm.xml"):
    path = tmp_path / name
    path.write_text(ARM.format(bodies=bodies, tail=tail))
    return path


def _one_line(exc_info, field):
    err = exc_info.value
    assert isinstance(err, ConfigError) and len(err.problems) == 1
    assert "\n" not in err.problems[0] and err.problems[0].startswith(f"{field} = ")
    return err.problems[0]


def test_a_users_arm_loses_its_actuators_and_keeps_its_joints(tmp_path):
    tail = """<actuator><motor name="m1" joint="j1" gear="100"/><position joint="j2" kp="50"/>
    </actuator><sensor><actuatorfrc actuator="m1"/><jointpos joint="j3"/></sensor>
    <keyframe><key name="home" qpos="0.1 0.2 0.3" ctrl="1 0.5"/>
    <key name="ready" qpos="0 0.5 -0.5" ctrl="0 0"/></keyframe>"""
    _arm(tmp_path, tail=tail)
    r = load_robot("arm.xml", "tip", base_dir=tmp_path)
    m = r.spec.compile()
    assert m.nu == 0 and m.nsensor == 1  # the joint sensor stays
    assert r.joints == ("j1", "j2", "j3")
    np.testing.assert_array_equal(r.home, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(r.posture("ready"), [0, 0.5, -0.5])
    np.testing.assert_array_equal(r.posture("missing"), r.qpos0)
    assert np.isinf(r.ranges[0]).all() and tuple(r.ranges[2]) == (-1, 1)
    assert load_robot("arm.xml", "tip", base_dir=tmp_path).spec is not r.spec  # fresh


def test_a_users_arm_may_include_files_from_its_folder(tmp_path, monkeypatch):
    (tmp_path / "links.xml").write_text(f"<mujoco><worldbody>{HINGES}"
                                        "</worldbody></mujoco>")
    (tmp_path / "arm.xml").write_text('<mujoco><include file="links.xml"/></mujoco>')
    monkeypatch.chdir(ROOT)
    assert load_robot(str(tmp_path / "arm.xml"), "tip").joints == ("j1", "j2", "j3")


def test_every_unusable_model_is_one_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as e:
        load_robot("missing.xml", "tip")
    assert "no such model file" in _one_line(e, "scene.model")

    with pytest.raises(ConfigError) as e:
        load_robot("builtin:pand", "tool")
    assert "did you mean 'builtin:panda'" in _one_line(e, "scene.model")

    (tmp_path / "bad.xml").write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ConfigError) as e:
        load_robot("bad.xml", "tip")
    assert "not a MuJoCo model: XML parse error" in _one_line(e, "scene.model")

    _arm(tmp_path, bodies='<body><geom type="mesh" mesh="nowhere"/></body>', name="mesh.xml")
    with pytest.raises(ConfigError) as e:
        load_robot("mesh.xml", "tip")
    assert "MuJoCo cannot compile it" in _one_line(e, "scene.model")

    _arm(tmp_path)
    with pytest.raises(ConfigError) as e:
        load_robot("arm.xml", "tpi")
    line = _one_line(e, "scene.tool_site")
    assert "its sites: tip" in line and "did you mean 'tip'" in line

    for kind in ("free", "ball"):
        _arm(tmp_path, bodies=f'<body><joint type="{kind}" name="loose"/><geom size="0.1"/>'
             f'{HINGES}</body>', name=f"{kind}.xml")
        with pytest.raises(ConfigError) as e:
            load_robot(f"{kind}.xml", "tip")
        assert f"joint 'loose' on the chain to the tool site 'tip' is a {kind} joint" in \
            _one_line(e, "scene.model")

    _arm(tmp_path, bodies=HINGES.replace('<joint name="j3" axis="0 1 0" '
                                                          'range="-1 1"/>', ""), name="two.xml")
    with pytest.raises(ConfigError) as e:
        load_robot("two.xml", "tip")
    assert "has 2 joint(s) (j1, j2); an arm needs at least 3" in _one_line(e, "scene.model")

    _arm(tmp_path, bodies=HINGES.replace(' name="j2"', ""), name="anon.xml")
    with pytest.raises(ConfigError) as e:
        load_robot("anon.xml", "tip")
    assert "the unnamed joint of body 'b'" in _one_line(e, "scene.model")

    monkeypatch.setattr(robot_module, "MAX_MODEL_BYTES", 100)
    with pytest.raises(ConfigError) as e:
        load_robot("arm.xml", "tip")
    assert "more than the 100 allowed" in _one_line(e, "scene.model")


def test_a_menagerie_robot_without_the_package_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco_menagerie", None)  # not installed
    with pytest.raises(ConfigError) as e:
        load_robot("menagerie:franka_emika_panda", "attachment_site")
    assert "pip install mujoco-menagerie" in _one_line(e, "scene.model")


def test_the_command_line_shows_a_bad_model_as_one_error_line(tmp_path):
    """An override naming a model that cannot be used: one error line, exit 2, no
    traceback, whichever command reads it."""
    (tmp_path / "bad.xml").write_text("<mujoco><worldbody><body></mujoco>")
    res = invoke("validate", "panda", f"scene.model={tmp_path / 'bad.xml'}")
    assert res.exit_code == 2 and res.stdout == "", res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: scene.model = "), res.stderr
    assert "not a MuJoCo model: XML parse error" in lines[0]
