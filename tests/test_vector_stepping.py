"""The vector env's choice between its serial and threaded kernels: the same result bit for bit
whichever steps, a choice made from measured step times (here made-up ones, so the decisions
are checked without a clock), and the ``threads`` option's checks; and its random starts,
drawn in bulk, equal to the Generator's own."""

from __future__ import annotations

import itertools
import math
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from forcerl_cli import load_experiment
from forcerl_cli.envs import ENV_ID, WallPushVectorEnv
from forcerl_cli.envs.vector import SteppingChooser
from forcerl_cli.errors import ConfigError, SimulationError
from forcerl_cli.sim import kernels
from forcerl_cli.sim import layouts as lay

SERIAL, THREADED = 400e-6, 200e-6  # step times of an idle machine [s]


def drive(chooser: SteppingChooser, serial: float, threaded: float, steps: int) -> list[bool]:
    """``steps`` steps whose kernel takes ``serial`` or ``threaded`` seconds; which ran."""
    used = []
    for _ in range(steps):
        used.append(chooser.threaded)
        chooser.record(threaded if chooser.threaded else serial)
    return used


def runs_of(used: list[bool]) -> list[tuple[bool, int]]:
    """The kernels in turn and how many steps each turn took."""
    return [(kind, len(list(steps))) for kind, steps in itertools.groupby(used)]


def test_calibration_takes_turns_and_chooses_the_faster_kernel():
    chooser = SteppingChooser()
    steps = calibrate(chooser, SERIAL, THREADED)
    turns = runs_of(drive(SteppingChooser(), SERIAL, THREADED, steps))
    assert [kind for kind, _ in turns[:4]] == [False, True, False, True]  # serial first
    # blocks of block_seconds; a kernel's first turn has one step more, not counted
    block = {False: chooser.block_seconds / SERIAL, True: chooser.block_seconds / THREADED}
    for i, (kind, n) in enumerate(turns):
        assert block[kind] <= n - (i < 2) <= block[kind] + 1
    assert not chooser.calibrating and chooser.threaded
    assert chooser.means == {False: pytest.approx(SERIAL), True: pytest.approx(THREADED)}
    assert all(drive(chooser, SERIAL, THREADED, 400))

    slow = SteppingChooser()
    drive(slow, SERIAL, 3 * SERIAL, 400)
    assert not slow.calibrating and not slow.threaded
    # within the margin the serial kernel stays: threading must win clearly
    close = SteppingChooser()
    drive(close, SERIAL, 0.97 * SERIAL, 400)
    assert not close.threaded


def calibrate(chooser: SteppingChooser, serial: float, threaded: float) -> int:
    """Steps until the chooser's calibration ends; how many."""
    steps = 0
    while chooser.calibrating:
        chooser.record(threaded if chooser.threaded else serial)
        steps += 1
    return steps


def test_a_kernel_measured_enough_takes_no_more_turns():
    """A threaded kernel 20x slower (another process on a CPU) is measured in few steps."""
    chooser = SteppingChooser()
    slow = 20 * SERIAL
    used = drive(chooser, SERIAL, slow, 2000)  # 0.8 s: before the first re-check
    assert sum(used) == 1 + math.ceil(chooser.calibrate_seconds / slow)  # warm-up + counted
    assert not chooser.threaded and not chooser.calibrating and chooser.calibrations == 1


def test_contention_that_starts_while_threaded_switches_to_serial_within_a_window():
    chooser = SteppingChooser()
    drive(chooser, SERIAL, THREADED, 400)
    assert chooser.threaded
    # another process takes a CPU: every threaded step now waits for its thread
    slow = 10 * SERIAL
    used = drive(chooser, SERIAL, slow, 400)
    # at most one window (and one step over) of the slow kernel, and its calibration turns
    assert sum(used) * slow <= chooser.window_seconds + chooser.calibrate_seconds + 4 * slow
    assert not chooser.threaded and chooser.switches == 1
    assert not any(used[-100:])
    # the other process ends: a later re-check finds threading faster again
    used = drive(chooser, SERIAL, THREADED, 20_000)
    assert chooser.threaded and chooser.switches == 2 and all(used[-100:])


@pytest.mark.parametrize("factor", [10, 100])
def test_rechecks_of_a_losing_kernel_grow_rarer_and_cost_little(factor):
    """Serial keeps winning: each re-check that keeps it doubles the interval (up to its cap),
    and no interval is shorter than the last probe's loss over ``max_probe_share``, so over a
    long run the probes of the threaded kernel take a small share of the time, however slow
    it is."""
    chooser = SteppingChooser()
    slow = factor * SERIAL
    calibrate(chooser, SERIAL, slow)
    starts, probe_time, total, was = [], 0.0, 0.0, False
    for i in range(200_000):  # 80 s of serial steps
        if chooser.calibrating and not was:
            starts.append(i)
        was = chooser.calibrating
        seconds = slow if chooser.threaded else SERIAL
        probe_time += seconds if chooser.threaded else 0.0
        total += seconds
        chooser.record(seconds)
    assert chooser.switches == 0 and not chooser.threaded
    assert probe_time / total < chooser.max_probe_share
    gaps = np.diff(starts) * SERIAL  # stepping time between re-checks [s], about
    assert len(gaps) >= 3 and all(np.diff(gaps) > 0)
    # a re-check waits for the end of its window; a calibration adds a few steps
    late = chooser.window_seconds + 0.05
    probe_loss = (1 + math.ceil(chooser.calibrate_seconds / slow)) * (slow - SERIAL)
    first = 2 * max(chooser.recheck_seconds, probe_loss / chooser.max_probe_share)
    assert first <= gaps[0] <= first + late
    assert gaps.max() <= chooser.max_recheck_seconds + late


def test_a_first_call_that_compiles_does_not_put_off_the_rechecks():
    """The threaded kernel's first call compiles it (10 s here): that is no measure of it, so
    the next re-check still comes after about ``recheck_seconds`` of stepping."""
    chooser = SteppingChooser()
    compiled = False
    stepping = 0.0
    while chooser.calibrations < 2:
        if chooser.threaded and not compiled:
            seconds, compiled = 10.0, True
        else:
            seconds = 3 * SERIAL if chooser.threaded else SERIAL
        if chooser.calibrations == 1 and not chooser.calibrating:
            stepping += seconds
        chooser.record(seconds)
    assert chooser.recheck_seconds <= stepping <= chooser.recheck_seconds + 0.3
    assert not chooser.threaded


def test_a_window_slower_than_the_other_kernel_rechecks_at_once():
    chooser = SteppingChooser()
    calibrate(chooser, SERIAL, 3 * SERIAL)
    assert not chooser.threaded
    # the serial kernel slows below the threaded one's last mean: one window, then a re-check
    window_steps = int(chooser.window_seconds / (4 * SERIAL)) + 1
    drive(chooser, 4 * SERIAL, 3 * SERIAL, window_steps - 1)
    assert not chooser.calibrating
    drive(chooser, 4 * SERIAL, 3 * SERIAL, 1)
    assert chooser.calibrating
    # a slower window that the other kernel would not beat by the margin re-checks nothing
    steady = SteppingChooser()
    calibrate(steady, SERIAL, 3 * SERIAL)
    drive(steady, 3 * SERIAL, 3 * SERIAL, window_steps * 2)
    assert not steady.calibrating


def run(vec: WallPushVectorEnv, steps: int, chooser: SteppingChooser | None = None):
    """Observations, rewards, flags and info of ``steps`` random-action steps, and the
    threads each step used."""
    obs, info = vec.reset(seed=3)
    if chooser is not None:
        vec.chooser = chooser
    rng = np.random.default_rng(11)
    out, threads = [(obs, info)], []
    for _ in range(steps):
        threads.append(vec.stepping_threads)
        out.append(vec.step(rng.integers(0, vec.single_action_space.n, vec.num_envs)))
    return out, threads


def assert_same(a, b):
    for x, y in zip(a, b, strict=True):
        for u, v in zip(x, y, strict=True):
            if isinstance(u, dict):
                assert u.keys() == v.keys()
                for key in u:
                    np.testing.assert_array_equal(u[key], v[key])
            else:
                np.testing.assert_array_equal(u, v)


@pytest.mark.skipif(kernels.thread_count() < 2, reason="one numba thread")
def test_serial_threaded_and_switching_give_the_same_steps_bit_for_bit():
    """Episodes of 12 steps, so that copies reset often; 16 copies with different physics."""
    kw = {"experiment": "fast", "max_episode_steps": 12}
    serial, used = run(WallPushVectorEnv(16, threads=1, **kw), 90)
    assert set(used) == {1}
    threaded, used = run(WallPushVectorEnv(16, threads=kernels.thread_count(), **kw), 90)
    assert set(used) == {kernels.thread_count()}
    assert_same(serial, threaded)
    # a chooser that re-checks at every step: the kernels take turns within the episodes
    turns = SteppingChooser(block_seconds=0.0, calibrate_seconds=0.0, window_seconds=0.0,
                            recheck_seconds=0.0, max_probe_share=math.inf)
    switching, used = run(WallPushVectorEnv(16, **kw), 90, turns)
    assert set(used) == {1, kernels.thread_count()}
    assert_same(serial, switching)


@pytest.mark.skipif(kernels.thread_count() < 2, reason="one numba thread")
def test_the_env_times_its_steps_and_its_chooser_decides():
    """By default the env feeds its kernel calls' times to its chooser, which ends its first
    calibration within a few hundred steps (each kernel needs 20 ms) and then names a kernel
    that the next step uses."""
    vec = WallPushVectorEnv(64, experiment="thesis")
    assert vec.threads is None and vec.chooser is not None and vec.chooser.calibrating
    vec.reset(seed=0)
    actions = np.zeros(64, np.int64)
    for _ in range(5000):
        vec.step(actions)
        if vec.chooser.calibrations:
            break
    chooser = vec.chooser
    assert chooser.calibrations == 1 and set(chooser.means) == {False, True}
    assert all(mean > 0 for mean in chooser.means.values())
    assert vec.stepping_threads == (kernels.thread_count() if chooser.threaded else 1)


def test_few_copies_or_one_thread_step_serially_by_default():
    vec = WallPushVectorEnv(kernels.PARALLEL_MIN_COPIES - 1, experiment="fast")
    assert vec.chooser is None and vec.stepping_threads == 1
    assert WallPushVectorEnv(16, experiment="fast", threads=1).chooser is None


@pytest.mark.parametrize("threads", [0, -1, True, 1.5, "2", kernels.thread_count() + 1])
def test_threads_must_be_none_or_a_thread_count(threads):
    top = kernels.thread_count()
    message = (f"threads {threads!r}: must be None (measure and choose) or an integer from 1 "
               f"(serial) to {top} (NUMBA_NUM_THREADS)")
    with pytest.raises(ConfigError) as err:
        WallPushVectorEnv(4, experiment="fast", threads=threads)
    assert str(err.value) == message
    with pytest.raises(ConfigError, match="threads"):
        gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point",
                     threads=threads)


@pytest.mark.parametrize("overrides", [[], ["perturbation.wall_tilt=7", "wall.x1=0.55"]])
def test_starts_from_bulk_draws_equal_the_generators_own(overrides):
    """``kernels.sample_start_from`` on numbers drawn by ``Generator.random(k)`` gives the
    starts ``kernels.sample_start`` draws from the same Generator, also across refills of a
    buffer too short for one start (two numbers: one pose a time)."""
    p = kernels.pack(load_experiment("fast", overrides))
    for size in (2, 64):
        mine, theirs = np.random.default_rng(4), np.random.default_rng(4)
        u, used = np.empty(size), size
        for _ in range(50):
            st_a, st_b = np.zeros(lay.N_STATE), np.full(lay.N_STATE, 7.0)
            kernels.sample_start(p, theirs, st_a)
            tries = kernels.MAX_START_TRIES
            while True:
                if used == size:
                    u[:], used = mine.random(size), 0
                after = kernels.sample_start_from(p, u, used, tries, st_b)
                if after >= 0:
                    used = after
                    break
                tries -= (size - used) // 2
                used = size
            np.testing.assert_array_equal(st_a, st_b)
        assert theirs.random() == (u[used] if used < size else mine.random())


def test_starts_from_bulk_draws_give_up_after_their_tries():
    p = kernels.pack(load_experiment("fast"))
    p[:] = np.nan  # parameters that are not finite: no pose is a start
    st = np.zeros(lay.N_STATE)
    u = np.random.default_rng(0).random(64)
    assert kernels.sample_start_from(p, u, 0, 40, st) == -1  # the numbers ran out first
    with pytest.raises(SimulationError, match="no random start found"):
        kernels.sample_start_from(p, u, 0, 5, st)  # the tries did
    assert not st.any()


SOME_THREADS = """
import threading
import numpy as np
from forcerl_cli.envs import WallPushVectorEnv
out = []
for threads in (1, 2):
    vec = WallPushVectorEnv(9, experiment="fast", threads=threads)
    obs, _ = vec.reset(seed=1)
    rng = np.random.default_rng(2)
    steps = [vec.step(rng.integers(0, 37, 9))[:4] for _ in range(20)]
    out.append(np.concatenate([np.concatenate([np.ravel(x) for x in s]) for s in steps]))
    assert vec.stepping_threads == threads
    vec.close()
assert np.array_equal(out[0], out[1])
assert threading.active_count() == 1, threading.enumerate()  # close stopped the worker
print("ok")
"""


@pytest.mark.slow
def test_fewer_threads_than_allowed_step_alike_and_close_stops_the_worker():
    """threads=2 of 3 allowed: the same steps as serially, and ``close`` ends the worker."""
    env = dict(os.environ, NUMBA_NUM_THREADS="3")
    out = subprocess.run([sys.executable, "-c", SOME_THREADS], env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
