"""The surface task (``scene.task: surface``, the preset ``panda-surface``): what its learner
relies on.  The latch of a surface step says that its mean plate force lay in the band, so
that the table tells "on the plate, pressing in band" from "on the plate, not yet"."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from forcerl_cli.config import load_experiment
from forcerl_cli.evaluation.spatial import evaluation_starts
from forcerl_cli.sim import spatial_reference as ref
from forcerl_cli.sim.layouts import SC_FLOOR_FORCE
from forcerl_cli.sim.spatial import SpatialArm


@pytest.fixture(scope="module")
def arm() -> SpatialArm:
    return SpatialArm(load_experiment("panda-surface"), n_copies=1)


def in_band_direction(arm: SpatialArm) -> int:
    """The preset's one direction whose push into the plate lies in the band."""
    sc = arm.cfg.scene
    normal = -arm.directions[:, 2] * arm.force
    band = np.flatnonzero(np.abs(normal - sc.target_force) <= sc.force_tolerance * sc.target_force)
    assert len(band) == 1
    return int(band[0])


def test_the_latch_is_the_last_step_in_band_and_the_reference_agrees(arm):
    """Down until contact, then the in-band direction (sliding), two steps pushing harder
    (out of the band), then in band again: kernel and reference from one state."""
    slide, down = in_band_direction(arm), len(arm.directions) - 1
    harder = slide + 1  # the next direction nearer -z: 14 N
    arm.reset(0, (0.55, 0.0, 0.28))
    twin = mujoco.MjData(arm.models[0])
    mujoco.mj_copyData(twin, arm.models[0], arm.datas[0])
    carry = arm.C[0].copy()
    copy = ref.Copy(arm.models[0], twin, arm.P[0], carry, arm.info.dofs, arm.info.qadr,
                    arm.info.home)
    plan = [down] * 4 + [slide] * 6 + [harder] * 2 + [slide] * 4
    latch, slid = [], []
    for a in plan:
        r, s, st = arm.step(np.array([a]))
        r_ref, s_ref, st_ref = ref.learning_step(copy, arm.forces_of(np.array([a]))[0])
        assert r[0] == pytest.approx(r_ref, abs=1e-12) and s[0] == s_ref and st[0] == st_ref
        assert np.allclose(arm.C[0], carry, rtol=0, atol=1e-9)
        latch.append(arm.carry(0)["latch"])
        slid.append(arm.carry(0)["slid"])
    assert latch[:3] == [0.0] * 3  # in the air
    assert latch[6:10] == [1.0] * 4 and slid[9] > slid[6] > 0.0  # pressing 10 N, sliding
    assert latch[10:12] == [0.0, 0.0] and slid[11] == 0.0  # out of the band: back to 0
    assert latch[-1] == 1.0


def test_press_then_slide_succeeds_from_the_preset_start_box(arm):
    """The task is reachable: straight down until contact, then the in-band direction,
    succeeds from 20 starts of the start box within the evaluation's horizon."""
    cfg = arm.cfg
    starts = evaluation_starts(cfg, 20, 4242)
    many = SpatialArm(cfg, n_copies=len(starts))
    for i, x in enumerate(starts):
        many.reset(i, x)
    slide, down = in_band_direction(many), len(many.directions) - 1
    landed = np.zeros(len(starts), bool)
    ever = np.zeros(len(starts), bool)
    for _ in range(round(cfg.evaluation.duration / cfg.simulation.step_duration)):
        _, s, _ = many.step(np.where(landed, slide, down).astype(np.int64))
        ever |= s
        landed |= many.C[:, SC_FLOOR_FORCE] > 0.0
    assert ever.all()
