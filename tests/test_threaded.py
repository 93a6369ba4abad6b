"""The dense update's cache blocks on the FFT's threads (:mod:`epmflow.threaded`) take the
one-thread update's step bit for bit: the whole state (stresses, states, clocks, pool,
generator, step, strain, plastic count, running sums, per-row sums, yield angles, the hooks'
state) after hundreds of steps, on lattices of two and more cache blocks (uneven ones too),
under an imposed rate, an imposed stress, convection and in a channel with its inert wall
rows; and only where it applies."""

import numpy as np
import pytest

import epmflow
from conftest import quiet_state, whole_state
from epmflow.dynamics import BLOCK_SITES, cache_blocks
from epmflow.propagators.fft import HAVE_PYFFTW, available_cores
from epmflow.steppers.dense import bind_update
from epmflow.threaded import TeamUpdate, fftw_parallel, team_update

pytestmark = pytest.mark.skipif(not HAVE_PYFFTW or fftw_parallel() is None,
                                reason="needs pyFFTW with OpenMP threads")

DENSE = {"thinned_max_plastic": 0, "sparse_max_plastic": 0, "progress": False,
         "fft_threads": 2}


def flowing(cfg, seed=0):
    """Stresses ~ N((0, 0.25), 0.1), 5 % of the blocks plastic: hundreds of switches a step."""
    return quiet_state(cfg, 0.25, 0.1, seed, plastic_fraction=0.05)


def pair(cfg, state=None, threads=None):
    """Two simulations of ``cfg`` from the same state: the first with the one-thread update,
    the second with a team (of the transforms' threads, or of ``threads``)."""
    sims = [epmflow.Simulation(cfg, state=None if state is None else state.copy())
            for _ in range(2)]
    one, team = sims
    one.stepper("dense")._update = bind_update(one, team=False)
    if threads is None:
        team.stepper("dense")._update = bind_update(team)
    else:
        team.stepper("dense")._update = TeamUpdate(team, threads)
    assert isinstance(team.stepper("dense")._update, TeamUpdate)  # (else nothing is tested)
    assert not isinstance(one.stepper("dense")._update, TeamUpdate)
    return one, team


def assert_same_steps(one, team, steps):
    """``steps`` more steps of both, then their whole states compared bit for bit."""
    for sim in (one, team):
        sim.advance(steps)
    a, b = whole_state(one), whole_state(team)
    assert a["step"] == b["step"] > 0
    assert a["n_plastic"] > 0 and a["pool.cursor"] > 0  # (switches were taken)
    assert sorted(a) == sorted(b)
    for name in ("row_xx", "row_plastic_xx", "row_xy", "row_plastic_xy", "row_switches"):
        a[f"work.{name}"] = getattr(one.work, name).copy()  # (the last step's per-row sums)
        b[f"work.{name}"] = getattr(team.work, name).copy()
    differ = [k for k in a if not np.array_equal(np.asarray(a[k]), np.asarray(b[k]))]
    assert not differ, f"the team's step differs from the one-thread step in {differ}"


def test_cache_blocks_are_whole_rows_of_about_8192_sites():
    assert cache_blocks(128, 128) == (BLOCK_SITES // 128, 2)
    assert cache_blocks(100, 200) == (40, 3)  # two whole blocks and a short one
    assert cache_blocks(64, 64) == (128, 1)  # (more rows than the lattice has: one block)


@pytest.mark.parametrize("shape, protocol, loading, steps", [
    ((128, 128), "shear_rate", {"shear_rate": 0.05}, 600),
    ((100, 200), "shear_stress", {"shear_stress": 0.3}, 400),  # uneven blocks, creep
])
def test_the_team_takes_the_one_thread_step_bit_for_bit(shape, protocol, loading, steps):
    ly, lx = shape
    cfg = epmflow.default_config().replace(
        lattice={"lx": lx, "ly": ly}, run=DENSE, convection={"enabled": False},
        loading={"protocol": protocol, **loading})
    one, team = pair(cfg, flowing(cfg))
    assert team.stepper("dense")._update.blocks == cache_blocks(ly, lx)[1] >= 2
    assert_same_steps(one, team, steps)


def test_with_convection_and_in_calls_of_any_length():
    cfg = epmflow.default_config().replace(
        lattice={"lx": 128, "ly": 128}, run=DENSE,
        convection={"enabled": True, "offset_interval": 0.5},
        loading={"protocol": "shear_rate", "shear_rate": 0.05})
    one, team = pair(cfg, flowing(cfg, seed=3))
    one.advance(300)
    for n in (1, 2, 7, 90, 200):
        team.advance(n)
    assert_same_steps(one, team, 0)


@pytest.mark.parametrize("walls", ["boundary", "centre"])
def test_in_a_channel(walls):
    """The channel's hook around every step; with walls on the centre lines, the inert wall
    rows (never switching) in the first and the last block."""
    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 1024, "ly": 24}, run=DENSE, loading={"wall_stress": 0.5},
        channel={"walls": walls, "transient": 0.5})
    one, team = pair(cfg)
    assert team.stepper("dense")._update.blocks == 3
    assert one.lattice.inert.any() == (walls == "centre")
    assert_same_steps(one, team, 300)


@pytest.mark.parametrize("threads", [1, 3, 4])
def test_a_team_of_any_size_takes_every_block(threads):
    """A team of one, or of more threads than blocks (the runtime may also start fewer than
    asked, inside another parallel region): every block is taken once."""
    cfg = epmflow.default_config().replace(lattice={"lx": 128, "ly": 128}, run=DENSE,
                                           convection={"enabled": False})
    one, team = pair(cfg, flowing(cfg, seed=1), threads=threads)
    assert_same_steps(one, team, 200)


@pytest.mark.parametrize("change, why", [
    ({"run": {"fft_threads": 1}}, "one FFT thread"),
    ({"run": {"fft_backend": "scipy"}}, "not pyFFTW's threads"),
    ({"lattice": {"lx": 64, "ly": 64}}, "one cache block"),
    ({"material": {"rows": {"sigma_y": [1.0] * 64 + [1.2] * 64}}}, "per-block material"),
])
def test_where_it_does_not_apply_the_one_thread_update_steps(change, why):
    base = epmflow.default_config().replace(lattice={"lx": 128, "ly": 128}, run=DENSE,
                                            convection={"enabled": False})
    tables = {k: {**getattr(base, k).model_dump(), **v} for k, v in change.items()}
    sim = epmflow.Simulation(base.replace(**tables))
    assert team_update(sim) is None, why
    assert not isinstance(bind_update(sim), TeamUpdate), why


def test_the_default_job_uses_the_team_where_there_are_two_cores():
    sim = epmflow.Simulation(epmflow.default_config().replace(run={"progress": False}))
    sim.advance(3)
    update = sim.stepper("dense")._update
    if available_cores() >= 2:
        assert isinstance(update, TeamUpdate) and update.threads == sim.propagator.fft_threads
    else:
        assert not isinstance(update, TeamUpdate)
