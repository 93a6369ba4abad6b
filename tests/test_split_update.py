"""The Euler update split over two threads (:class:`epmflow.steppers.dense.SplitUpdate`): bit for
bit the one-thread step, over the whole state, on the lattices and materials it serves."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import epmflow
from conftest import assert_states_equal, quiet_state, whole_state
from epmflow.dynamics import BLOCK_SITES
from epmflow.simulation import Simulation
from epmflow.steppers import dense
from epmflow.steppers.dense import SplitUpdate, update_threads

DENSE = {"thinned_max_plastic": 0, "sparse_max_plastic": 0, "progress": False}


def shear(lx, ly, **material):
    return epmflow.default_config().replace(
        lattice={"lx": lx, "ly": ly}, material=material,
        loading={"shear_rate": 0.05}, run={**DENSE, "fft_threads": 2})


def channel(lx, ly):
    return epmflow.default_config("channel").replace(
        lattice={"lx": lx, "ly": ly}, loading={"wall_stress": 0.45},
        run={**DENSE, "fft_threads": 2})


CASES = {
    # two cache blocks (one per thread)
    "shear-128x128": shear(128, 128),
    # three blocks of 51 rows: the caller's half one block, the helper's two (the last short)
    "shear-160x120-rows": shear(160, 120, rows={"sigma_y": list(np.linspace(0.8, 1.2, 120)),
                                                 "tau": list(np.linspace(0.7, 1.3, 120))}),
    # the channel's hooks read the per-row sums of every step (its observables)
    "channel-1024x24": channel(1024, 24),
}


def _extras(sim) -> dict:
    """What :func:`whole_state` leaves out that the split writes: the per-row sums."""
    w = sim.work
    return {k: getattr(w, k).copy() for k in ("row_xx", "row_xy", "row_plastic_xx",
                                              "row_plastic_xy")}


def _dense(sim):
    return next(s for s in sim.steppers if s.name == "dense")


def _flowing(cfg):
    state = quiet_state(cfg, mean_xy=0.7, spread=0.3, seed=4)
    rng = np.random.default_rng(9)
    state.plastic[...] = rng.random(state.plastic.shape) < 0.1  # switches both ways at once
    return state


def _pair(cfg, monkeypatch, steps):
    out = []
    for threads in (1, 2):
        monkeypatch.setattr(dense, "SPLIT_MIN_SITES", 1 if threads == 2 else 10**12)
        sim = Simulation(cfg, state=_flowing(cfg))
        sim.advance(steps)
        out.append(sim)
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_the_split_update_is_the_one_thread_update_over_the_whole_state(case, monkeypatch):
    cfg = CASES[case]
    one, two = _pair(cfg, monkeypatch, 300)
    assert isinstance(_dense(two)._update, SplitUpdate)
    assert not isinstance(_dense(one)._update, SplitUpdate)
    a, b = whole_state(one), whole_state(two)
    assert a["n_plastic"] > 0 and a["pool.cursor"] > 1000, a["pool.cursor"]  # it switched
    assert_states_equal(a, b, rtol=0, atol=0, what=case)
    for key, value in _extras(one).items():
        np.testing.assert_array_equal(value, _extras(two)[key], err_msg=key)


def test_the_helper_thread_takes_the_upper_rows(monkeypatch):
    """The upper half runs on another thread while the caller runs the lower one (a split that
    ran both halves on the caller's thread would pass the equality above)."""
    cfg = CASES["shear-160x120-rows"]
    monkeypatch.setattr(dense, "SPLIT_MIN_SITES", 1)
    sim = Simulation(cfg, state=_flowing(cfg))
    sim.advance(1)
    update = _dense(sim)._update
    assert (update.half, update.rows) == (51, 120)
    calls = []
    blocks = update._blocks

    def recording(*args):
        calls.append((threading.get_ident(), args[5], args[6]))
        return blocks(*args)

    update._blocks = recording
    sim.advance(3)
    assert len(calls) == 6
    mine = {c for c in calls if c[0] == threading.get_ident()}
    theirs = {c for c in calls if c[0] != threading.get_ident()}
    assert {c[1:] for c in mine} == {(0, 51)} and {c[1:] for c in theirs} == {(51, 120)}


def test_a_busy_helper_runs_both_halves_here_to_the_same_bits(monkeypatch):
    cfg = CASES["shear-128x128"]
    one, _ = _pair(cfg, monkeypatch, 50)
    monkeypatch.setattr(dense, "SPLIT_MIN_SITES", 1)
    sim = Simulation(cfg, state=_flowing(cfg))
    with dense._HELPER.busy:  # (another simulation stepping on another thread)
        sim.advance(50)
    assert_states_equal(whole_state(one), whole_state(sim), rtol=0, atol=0)


def test_update_threads_follow_the_budget_and_the_size():
    big = Simulation(shear(128, 128))
    assert big.lattice.sxx.size >= 2 * BLOCK_SITES
    assert update_threads(big) == 2
    assert update_threads(Simulation(shear(128, 128).replace(run={"fft_threads": 1}))) == 1
    assert update_threads(Simulation(shear(64, 64))) == 1  # (below SPLIT_MIN_SITES)
    assert update_threads(Simulation(shear(2048, 4))) == 1  # (one cache block)
