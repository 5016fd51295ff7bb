"""Steps shared by threads (``sim.sharing``): the claims hand out every copy once, a worker
that wakes late finds nothing, a failed worker is reported instead of hanging the step, and
workers stop when told.  The kernels built on it are checked bit for bit against the serial
ones in tests/test_kernels.py and tests/test_spatial_env.py."""

import threading

import numpy as np
import pytest
from numba import njit

from forcerl_cli.sim import sharing


def test_claims_cover_every_copy_once_and_end_with_the_step():
    ctl = np.zeros(sharing.N_CTL, np.int64)
    sharing.begin(ctl, 7)
    starts = []
    while (k := sharing.claim(ctl, 7, 10, 4)) >= 0:
        starts.append(k)
        sharing.finished(ctl, min(4, 10 - k))
    assert starts == [0, 4, 8]
    assert ctl[sharing.CTL_DONE] == 10
    sharing.wait_all(ctl, 10)  # returns at once: all done
    sharing.begin(ctl, 8)
    assert sharing.claim(ctl, 7, 10, 4) == -1  # a late worker of step 7 finds nothing
    assert sharing.claim(ctl, 8, 10, 4) == 0


def test_a_failed_worker_is_raised_on_the_calling_thread_not_waited_for():
    def serve(ctl):
        raise ValueError("boom")

    workers = sharing.Workers(2, 4, serve, ())
    workers._threads[0].join(timeout=10)
    sharing.begin(workers.ctl, workers.next_tag())
    sharing.claim(workers.ctl, workers.tag, 4, 1)  # a chunk nobody will finish
    sharing.wait_all(workers.ctl, 4)  # gives up: a worker failed
    with pytest.raises(RuntimeError, match="a stepping thread failed: ValueError\\('boom'\\)"):
        workers.check()
    workers.close()


@njit(nogil=True)
def _idle_serve(ctl):
    # a worker that waits for steps and does nothing with them, until told to stop
    tag = 0
    while tag >= 0:
        tag = sharing.await_step(ctl, tag)


def test_workers_stop_when_closed_or_collected():
    serve = _idle_serve
    workers = sharing.Workers(3, 8, serve, ())
    threads = list(workers._threads)
    assert all(t.is_alive() for t in threads)
    workers.close()
    assert not any(t.is_alive() for t in threads)
    workers.close()  # again: nothing to do

    collected = sharing.Workers(2, 8, serve, ())
    thread = collected._threads[0]
    del collected
    thread.join(timeout=10)
    assert not thread.is_alive()
    assert threading.active_count() >= 1


@pytest.mark.parametrize("threads, n", [(1, 8), (2, 0), (2, sharing.MAX_COPIES)])
def test_bad_sizes_are_refused(threads, n):
    with pytest.raises(ValueError, match="need threads >= 2"):
        sharing.Workers(threads, n, lambda ctl: None, ())
