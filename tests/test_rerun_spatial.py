"""Rerun in 3-D for spatial runs: the recording of an episode (verified by ``rerun rrd
verify``), every link capsule where MuJoCo has it, a spatial trace that round-trips through
``forcerl replay``, and ``forcerl watch`` of a spatial run into a file."""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from clirun import invoke

pytest.importorskip("rerun")
pytest.importorskip("mujoco")
needs_rerun_exe = pytest.mark.skipif(shutil.which("rerun") is None,
                                     reason="the rerun executable is not installed")

STEPS = 12  # learning steps of the scripted episode (0.6 s)


@pytest.fixture(scope="module")
def cfg():
    from forcerl_cli import load_experiment

    return load_experiment("panda", ["evaluation.duration=0.3"])


@pytest.fixture(scope="module")
def scripted(cfg):
    """A scripted episode through the face: the tool pushed down and sideways from above
    the opening, recorded step by step as a watch records it; (arm, episode)."""
    from forcerl_cli.sim.spatial import SpatialArm
    from forcerl_cli.viz.watch_spatial import record

    arm = SpatialArm(cfg)
    info = arm.info
    start = info.goal + 0.06 * info.R[:, 2] + np.array([0.03, 0.02, 0.0])
    push = np.array([-cfg.control.force * info.R[:, 2] + [-3.0, -2.0, 0.0]])
    return arm, record(arm, lambda obs: push, start, STEPS, stop=False)


@pytest.fixture
def rerun_on(monkeypatch, tmp_path):
    monkeypatch.setenv("RERUN", "on")
    monkeypatch.chdir(tmp_path)


def chunks(path):
    """The chunks of a recording that ``rerun rrd verify`` accepts (asserted), by entity:
    [(static, record batch), ...]."""
    from rerun.chunk import RrdReader

    v = subprocess.run(["rerun", "rrd", "verify", str(path)], capture_output=True, text=True)
    assert v.returncode == 0, v.stderr
    out = {}
    for ch in RrdReader(str(path)).stream().to_chunks():
        out.setdefault(str(ch.entity_path), []).append((ch.is_static, ch.to_record_batch()))
    return out


def column(batches, name):
    """The rows of component column ``name`` over an entity's chunks, as a float array."""
    rows = [row for _, rb in batches if name in rb.schema.names
            for row in rb.column(name).to_pylist()]
    return np.array([r[0] for r in rows], dtype=np.float64)


def rotate(xyzw, v):
    x, y, z, w = xyzw
    u = np.array([x, y, z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


@needs_rerun_exe
def test_the_episode_records_every_link_capsule_where_mujoco_has_it(scripted, rerun_on,
                                                                   tmp_path):
    import mujoco
    import rerun as rr

    from forcerl_cli.viz import rerun_spatial as rs

    arm, ep = scripted
    m = arm.model
    rec = rr.RecordingStream("forcerl-test")
    rec.save(str(tmp_path / "ep.rrd"), default_blueprint=rs.blueprint())
    views = rs.EpisodeViews(rec, arm.cfg, m, arm.info)
    assert views.show(ep) == STEPS + 1
    rec.flush()
    rec.disconnect()
    got = chunks(tmp_path / "ep.rrd")
    capsules = {e for e, b in got.items()
                if any("Capsules3D:lengths" in rb.schema.names for _, rb in b)}
    links = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
    assert len(links) >= 7 and capsules == {views.sh.geom_paths[g] for g in links}
    d = mujoco.MjData(m)
    k = STEPS  # the last sample: the arm moved and pressed
    d.qpos[:] = ep.qpos[k]
    mujoco.mj_kinematics(m, d)
    for g in links:
        b = m.geom_bodyid[g]
        body = views.sh.body_paths[b]
        pos = column(got[body], "Transform3D:translation")
        quat = column(got[body], "Transform3D:quaternion")
        moves = m.body_weldid[b] != 0  # the base is fixed: its pose once, static
        assert len(pos) == (STEPS + 1 if moves else 1)
        assert all(static != moves for static, _ in got[body])
        if not moves:
            pos, quat = np.repeat(pos, STEPS + 1, 0), np.repeat(quat, STEPS + 1, 0)
        geom = got[views.sh.geom_paths[g]]
        t0 = column(geom, "Capsules3D:translations")[0]
        q0 = column(geom, "Capsules3D:quaternions")[0]
        length = column(geom, "Capsules3D:lengths")
        ends = [pos[k] + rotate(quat[k], t0 + rotate(q0, np.array([0.0, 0.0, s])))
                for s in (0.0, float(length[0] if length.ndim == 1 else length[0, 0]))]
        axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
        mine = sorted([tuple(np.round(e, 6)) for e in ends])
        theirs = sorted([tuple(np.round(d.geom_xpos[g] + s * axis, 6)) for s in (-1, 1)])
        np.testing.assert_allclose(mine, theirs, atol=1e-5)
    for name in ("command", "contact"):
        assert len(column(got[f"/world/force/{name}"], "Arrows3D:vectors")) == STEPS + 1
    for curve in ("height", "floor_force", "force", "reward", "success"):
        assert sum(rb.num_rows for _, rb in got[f"/spatial/{curve}/run_000"]) >= STEPS + 1
    assert "/world/bodies/forcerl_plate/opening" in got  # the opening, a static wire box


@needs_rerun_exe
def test_a_spatial_trace_round_trips_through_replay(cfg, scripted, rerun_on, tmp_path):
    from forcerl_cli.io import spatial_trace as st
    from forcerl_cli.io.mcap_reader import read_trace

    arm, ep = scripted
    path = st.write(tmp_path / "spatial.mcap", cfg, [ep, ep], arm.model.nq, arm.model.nv)
    check = subprocess.run(["rerun", "mcap", "check", str(path)], capture_output=True,
                           text=True)  # Rerun's MCAP importer takes it as it is
    assert check.returncode == 0 and "/spatial/sim" in check.stdout, check.stderr
    back = st.read_episodes(read_trace(path))
    assert len(back) == 2
    for b in back:  # bit for bit
        np.testing.assert_array_equal(b.qpos, ep.qpos)
        np.testing.assert_array_equal(b.qvel, ep.qvel)
        np.testing.assert_array_equal(b.plate, ep.plate)
        for k, v in ep.columns.items():
            np.testing.assert_array_equal(b.columns[k], v, err_msg=k)
    res = invoke("replay", path, "--rrd", "r.rrd")
    assert res.exit_code == 0, res.output
    assert "2 episodes, 26 samples" in res.stdout
    got = chunks(tmp_path / "r.rrd")
    hand = column(got["/world/bodies/link7"], "Transform3D:translation")
    assert len(hand) == 2 * (STEPS + 1)  # both episodes' poses, recomputed from qpos
    lines = [row for _, rb in got["/log"] for row in rb.column("TextLog:text").to_pylist()]
    assert len(lines) == 4  # each episode's start and end


def test_a_damaged_spatial_trace_is_one_line(cfg, scripted, tmp_path):
    from forcerl_cli.io import spatial_trace as st
    from forcerl_cli.io.mcap_writer import TraceWriter

    arm, ep = scripted
    path = st.write(tmp_path / "s.mcap", cfg, [ep], arm.model.nq, arm.model.nv)
    from forcerl_cli.io.mcap_reader import read_trace

    meta = read_trace(path).metadata
    meta["forcerl.run"]["nq"] = "99"  # claims a model no trace holds
    with TraceWriter(tmp_path / "bad.mcap", meta):
        pass
    res = invoke("replay", tmp_path / "bad.mcap", "--rrd", tmp_path / "bad.rrd")
    assert res.exit_code == 2 and "nq = '99'" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad.rrd").exists()


@pytest.fixture(scope="module")
def spatial_run(cfg, tmp_path_factory):
    """A spatial table run folder before its first episode (its config only: the greedy
    policy is the table's initial guide)."""
    run = tmp_path_factory.mktemp("spatial") / "run"
    run.mkdir()
    (run / "config.yaml").write_text(cfg.to_yaml())
    return run


@needs_rerun_exe
def test_watch_of_a_spatial_run_plays_the_evaluations_episodes_into_a_file(
        cfg, spatial_run, rerun_on, tmp_path):
    from forcerl_cli.evaluation.spatial import evaluate_spatial_policy
    from forcerl_cli.io import spatial_trace as st
    from forcerl_cli.io.mcap_reader import read_trace
    from forcerl_cli.viz.watch_spatial import load_spatial_greedy

    res = invoke("watch", spatial_run, "-n", 2, "--rrd", "w.rrd", "--trace", "w.mcap")
    assert res.exit_code == 0, res.output
    assert res.stderr == ""
    lines = [x for x in res.stdout.splitlines() if x.startswith("episode ")]
    assert len(lines) == 2 and "-> w.rrd and w.mcap" in res.stdout
    got = chunks(tmp_path / "w.rrd")
    n = round(0.3 / cfg.simulation.step_duration) + 1  # the start and every step
    assert len(column(got["/world/bodies/link7"], "Transform3D:translation")) <= 2 * n
    episodes = st.read_episodes(read_trace(tmp_path / "w.mcap"))
    # the same episodes as the test protocol's first two starts, for the same policy
    greedy = load_spatial_greedy(spatial_run)
    from forcerl_cli.sim.spatial import SpatialArm

    act = greedy.act_for(SpatialArm(cfg))
    ref = evaluate_spatial_policy(cfg, act, n_starts=2)
    for line, ep, sr in zip(lines, episodes, ref.starts, strict=True):
        np.testing.assert_array_equal(ep.start, sr.start)
        assert len(ep) == sr.steps + 1
        assert ep.success == (sr.outcome == "success")
        assert f"peak floor force {sr.peak_floor_force_n:.1f} N" in line


def test_watch_refuses_a_bad_spatial_start_in_one_line(spatial_run, rerun_on):
    res = invoke("watch", spatial_run, "--start", "1,1", "--rrd", "x.rrd")
    assert res.exit_code == 2 and "X,Y,Z" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    far = invoke("watch", spatial_run, "--start", "0.55,0,2.5", "--rrd", "x.rrd")
    assert far.exit_code == 2 and "cannot reach it" in far.stderr
    assert not Path("x.rrd").exists()  # refused before any file was made


def test_a_live_viewer_gets_the_episode_at_the_speed_asked(scripted, rerun_on, tmp_path):
    """Paced at 2x real time, the episode's chunks wait for their simulated time: the last
    is sent when half the episode's duration has passed on the clock."""
    import rerun as rr

    from forcerl_cli.viz import rerun_spatial as rs

    arm, ep = scripted
    now = [0.0]
    waits = []

    def sleep(s):
        waits.append(s)
        now[0] += s

    rec = rr.RecordingStream("forcerl-test")
    rec.save(str(tmp_path / "live.rrd"))
    views = rs.EpisodeViews(rec, arm.cfg, arm.model, arm.info, speed=2.0, chunk_s=0.1,
                            sleep=sleep, clock=lambda: now[0])
    views.show(ep)
    rec.flush()
    rec.disconnect()
    duration = float(ep.columns["t"][-1])
    assert len(waits) == -(-len(ep) // 2)  # chunks of 2 samples (0.1 s of 0.05 s steps)
    assert now[0] == pytest.approx(duration / 2.0)


@needs_rerun_exe
def test_replay_says_when_the_robot_changed_since_the_trace(cfg, scripted, rerun_on, tmp_path):
    from forcerl_cli.io import spatial_trace as st

    arm, ep = scripted
    same = st.write(tmp_path / "same.mcap", cfg, [ep], arm.model.nq, arm.model.nv,
                    robot=arm.info.robot.sha256)
    other = st.write(tmp_path / "other.mcap", cfg, [ep], arm.model.nq, arm.model.nv,
                     robot="0" * 64)
    assert invoke("replay", same, "--rrd", "a.rrd").stderr == ""
    res = invoke("replay", other, "--rrd", "b.rrd")
    assert res.exit_code == 0 and "the robot's model (builtin:panda) has changed" in res.stderr


def test_a_users_model_shows_what_mujocos_viewer_shows():
    """Geoms of groups 0-2 are drawn (a collision copy in group 3 is not, as in MuJoCo's
    viewer), a type Rerun cannot draw is counted, names become unique entity paths, and a
    mesh's vertices sit where MuJoCo puts them."""
    import mujoco

    from forcerl_cli.viz import rerun_spatial as rs

    m = mujoco.MjModel.from_xml_string("""
    <mujoco><asset><hfield name="h" nrow="3" ncol="3" size="1 1 0.1 0.1"/>
      <mesh name="tet" vertex="0 0 0  0.1 0 0  0 0.1 0  0 0 0.1"/></asset>
    <worldbody><geom type="hfield" hfield="h"/>
      <body name="a b" pos="0.3 0 0.2" euler="20 10 30"><joint/>
        <geom name="x/y" type="capsule" size=".02 .1"/>
        <geom name="x y" type="sphere" size=".02"/>
        <geom name="collision" type="box" size=".1 .1 .1" group="3"/>
        <geom type="mesh" mesh="tet" pos="0.05 0 0" euler="0 40 0"/>
      </body></worldbody></mujoco>""")
    sh = rs.shapes(m)
    assert sh.geom_paths[1:4] == ("/world/bodies/a_b/x_y", "/world/bodies/a_b/x_y_2", None)
    assert sh.kinds == {"capsule": 1, "sphere": 1, "mesh": 1} and sh.undrawn == {"hfield": 1}
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    g = 4
    verts = rs.geom_archetype(m, g).vertex_positions.as_arrow_array().to_numpy(
        zero_copy_only=False)
    verts = np.stack(verts) if verts.dtype == object else verts.reshape(-1, 3)
    body = m.geom_bodyid[g]
    world = d.xpos[body] + verts @ d.xmat[body].reshape(3, 3).T
    mesh = m.mesh_vert[m.mesh_vertadr[0]:m.mesh_vertadr[0] + m.mesh_vertnum[0]]
    expected = d.geom_xpos[g] + mesh @ d.geom_xmat[g].reshape(3, 3).T
    np.testing.assert_allclose(world, expected, atol=1e-6)


def test_a_recorded_episodes_outcome_is_the_test_protocols(cfg, scripted):
    """A press straight down into the opening (contact, the latch, the floor) classified
    from its record as the test protocol classifies the same policy from the same start."""
    from forcerl_cli.evaluation.spatial import down_direction, evaluate_spatial_policy
    from forcerl_cli.viz.watch_spatial import outcome_of, record

    arm, _ = scripted
    start = arm.info.goal + 0.06 * arm.info.R[:, 2]
    down = down_direction(arm.directions)
    ref = evaluate_spatial_policy(cfg, lambda obs: np.full(len(obs), down),
                                  starts=start[None], duration=STEPS * 0.05).starts[0]
    mine = record(arm, lambda obs: np.array([down]), start, STEPS)
    assert ref.outcome in ("success", "recess_no_hold")  # it pressed through the opening
    assert outcome_of(mine) == ref.outcome and len(mine) == ref.steps + 1
    assert mine.success_time == ref.success_s
    assert float(mine.columns["floor_force"][1:].max()) == ref.peak_floor_force_n
