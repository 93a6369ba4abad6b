"""Every registered stepper against the dense reference, through the registry.

Each stepper declares what it reproduces (:data:`EXACTNESS`): the dense *trajectory* up to
round-off (sparse, the GPU stepper run on NumPy) or its *law* (thinned segments, event-driven
jumps: the same Markov chain with other draws). A stepper added to the registry without an
entry here fails :func:`test_every_stepper_declares_what_it_reproduces`.
"""

import numpy as np
import pytest

import epmflow
from epmflow.analysis.flowcurve import batch_sem
from epmflow.dynamics import NEVER
from epmflow.simulation import Simulation
from epmflow.steppers import STEPPERS, Stepper
from epmflow.steppers.gpu import XP_ENV

EXACTNESS = {"gpu": "trajectory", "thinned": "law", "jump": "law", "sparse": "trajectory",
             "dense": "trajectory"}
# what each stepper needs switched on in [run] to be asked at all
ENABLE = {"gpu": {"backend": "gpu"}, "thinned": {"thinned_max_plastic": 10**6},
          "jump": {"event_driven": True, "thinned_max_plastic": 0},
          "sparse": {"sparse_max_plastic": 10**6}, "dense": {}}
OFF = {"thinned_max_plastic": 0, "sparse_max_plastic": 0, "event_driven": False}


@pytest.fixture(autouse=True)
def numpy_gpu(monkeypatch):
    monkeypatch.setenv(XP_ENV, "numpy")  # the GPU stepper's logic on NumPy


def shear(rate=1e-2, n=16, protocol="shear_rate", **run):
    r = {"progress": False, **OFF, **run}
    return epmflow.default_config().replace(
        lattice={"lx": n, "ly": n}, run=r,
        loading={"protocol": protocol, "shear_rate": rate, "shear_stress": 0.45})


def test_every_stepper_declares_what_it_reproduces():
    assert set(STEPPERS) == set(EXACTNESS) == set(ENABLE)
    assert list(STEPPERS)[-1] == "dense"  # the one that always applies is asked last
    priorities = [cls.priority for cls in STEPPERS.values()]
    assert priorities == sorted(priorities)
    assert all(issubclass(cls, Stepper) for cls in STEPPERS.values())


@pytest.mark.parametrize("name", list(STEPPERS))
def test_supports_follows_the_configuration(name):
    """Each stepper applies where it is switched on, and only there."""
    cls = STEPPERS[name]
    on = shear(**ENABLE[name])
    assert cls.supports(epmflow.protocols.build_protocol(on), on)
    sim = Simulation(on)
    assert name in [s.name for s in sim.steppers]
    if name != "dense":  # dense applies on every CPU run
        off = shear()
        assert not cls.supports(epmflow.protocols.build_protocol(off), off)
    channel = epmflow.default_config("channel").replace(run={**OFF, **ENABLE[name]})
    with_hooks = cls.supports(epmflow.protocols.build_protocol(channel), channel)
    if name == "gpu":  # asked for explicitly: refuses what it cannot do, with the reason
        with pytest.raises(ValueError, match="periodic geometry without step hooks"):
            Simulation(channel)
    else:  # the channel's hook needs every step
        assert with_hooks == (name in ("sparse", "dense"))


def flowing(rate=1e-2, n=16, steps=3000, protocol="shear_rate"):
    sim = Simulation(shear(rate, n, protocol))
    sim.advance(steps)
    return sim


@pytest.mark.parametrize("name", [n for n, e in EXACTNESS.items() if e == "trajectory"])
@pytest.mark.parametrize("protocol", ["shear_rate", "shear_stress"])
def test_exact_steppers_follow_the_dense_trajectory(name, protocol):
    """From a flowing state, the stepper (with dense steps where it does not want the state)
    and dense steps alone: the same switches, stresses to round-off, the same generator."""
    base = flowing(protocol=protocol)
    assert base.n_plastic > 0
    ref = Simulation(base.config, snapshot=base.snapshot())
    other = Simulation(base.config.replace(run=ENABLE[name]), snapshot=base.snapshot())
    for sim in (ref, other):
        sim.advance(800)
    other.sync_host()
    assert other.path_steps[name] > 0
    np.testing.assert_array_equal(other.state.plastic, ref.state.plastic)
    np.testing.assert_allclose(other.state.stress, ref.state.stress, rtol=0, atol=1e-10)
    np.testing.assert_allclose(other.totals, ref.totals, rtol=1e-11, atol=1e-9)
    assert int(other.pool.cursor[0]) == int(ref.pool.cursor[0])


LOW_RATE = {"thinned": 3e-3, "jump": 1e-3}  # where each takes a good share of the steps


@pytest.mark.parametrize("name", [n for n, e in EXACTNESS.items() if e == "law"])
def test_law_exact_steppers_give_the_dense_steady_state(name):
    """A low-rate run largely on the stepper against dense steps alone: the same steady
    stress and plastic fraction within 4 combined standard errors."""
    res = {}
    for key, run in (("ref", {}), ("other", ENABLE[name])):
        sim = Simulation(shear(LOW_RATE[name], 16, **run, seed=3))
        sim.advance(20000)
        windows = []
        for _ in range(60):
            t0 = sim.totals.copy()
            sim.advance(1000)
            d = sim.totals - t0
            windows.append(d[2:4] / d[0])  # <sigma_xy>, plastic fraction
        res[key] = np.array(windows)
        if key == "other":
            assert sim.path_steps[name] > 0.1 * sim.state.step
    for col in (0, 1):
        (m1, e1), (m2, e2) = batch_sem(res["other"][:, col]), batch_sem(res["ref"][:, col])
        assert abs(m1 - m2) < 4 * np.hypot(e1, e2), (name, col, m1, e1, m2, e2)


def startup(run, waiting=3.0, rate=0.1):
    return shear(rate, 16, protocol="startup", **run).replace(startup={"waiting_time": waiting})


@pytest.mark.parametrize("name", list(STEPPERS))
def test_no_stepper_runs_past_a_drive_change(name):
    """Start-up after a rest: the drive changes at t_w. On every path the strain is exactly
    0 up to t_w and the imposed rate times (t - t_w) after; steppers that assume a constant
    drive take steps in both stages and end their bookkeeping at the change."""
    sim = Simulation(startup(ENABLE[name]))
    wait = int(round(3.0 / sim.dt))
    strains = []
    for chunk in (7, 150, 64, 143, 500, 1000):  # crosses the change inside a chunk
        sim.advance(chunk)
        strains.append((sim.state.step, sim.state.strain))
    for step, strain in strains:
        expected = max(0, step - wait) * sim.dt * 0.1
        assert strain == pytest.approx(expected, abs=1e-13), (step, strain)
    assert sim.protocol.drive(wait - 1).steps == 1 and sim.protocol.drive(wait).steps == NEVER
    assert sim.path_steps[name] > 0
    if name == "thinned":  # a segment ended at the change and another opened after it
        assert sim.stepper("thinned").counters()["segments"] >= 2


def test_drive_changing_every_step_is_left_to_dense_and_sparse():
    """Oscillatory shear changes its drive every step: thinned segments and jumps do not
    take it (their bounds assume a constant drive); dense and sparse steps do."""
    cfg = shear(1.0, 16, protocol="oscillatory", thinned_max_plastic=10**6,
                event_driven=True).replace(loading={"strain_amplitude": 0.3,
                                                    "angular_frequency": 0.5})
    sim = Simulation(cfg)
    sim.advance(2000)
    paths = sim.path_steps
    assert paths["thinned"] == 0 and paths["jump"] == 0
    assert paths["dense"] + paths["sparse"] == 2000


@pytest.mark.parametrize("name", [n for n in STEPPERS if n != "gpu"])
def test_a_stepper_alone_continues_any_other(name):
    """``use_steppers`` hands a run from one path to another at any step: the state is
    complete between calls (a thinned segment's lazy field evaluated, clocks current)."""
    sim = Simulation(shear(3e-3, 16, thinned_max_plastic=10**6))
    sim.advance(5000)
    before = sim.state.copy()
    sim.use_steppers(*([name, "dense"] if name != "dense" else ["dense"]))
    fresh = Simulation(sim.config.replace(run=OFF), state=before)
    np.testing.assert_array_equal(fresh.state.stress, sim.state.stress)
    assert sim.advance(500) == 500
    assert np.isfinite(sim.state.stress).all()
    assert sim.n_plastic == int(sim.state.plastic.sum())
