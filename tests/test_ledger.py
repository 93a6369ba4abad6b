"""The drive's one strain law, the ledger that closes every step, and what they carry: the
elastic energy and the stress ramp (docs/design.md)."""

import re

import numba
import numpy as np
import pytest

import epmflow
from epmflow.drive import NEVER, STRAIN_RATE_C, Drive, strain_rate
from epmflow.ledger import SERIES, SUMS, blank_ledger, close_drift, close_step, drift_energy
from epmflow.simulation import Simulation
from epmflow.steppers import STEPPERS

OFF = {"thinned_max_plastic": 0, "sparse_max_plastic": 0}


@numba.njit
def _compiled_rate(drive, pl_rate):
    return strain_rate(drive, pl_rate)


@numba.njit
def _close(ledger, drive, dt, n_plastic, inv_n, mxx, mxy, rate, energy):
    close_step(ledger, drive, dt, n_plastic, inv_n, mxx, mxy, rate, energy)


@numba.njit
def _drift(ledger, drive, dt, q0, k, rxx, rxy, re, inv_mu, n_after, inv_n):
    close_drift(ledger, drive, dt, q0, k, rxx, rxy, re, inv_mu, n_after, inv_n)


def test_named_drives_and_the_one_strain_law():
    """Imposed rate: the rate, whatever the plastic rate; imposed stress: the plastic rate
    plus Sigma_dot / mu; rest: the plastic rate. The Python and compiled laws agree."""
    at_rate = Drive.at_rate(0.02, mu=2.0, steps=5)
    assert (at_rate.ext_xx, at_rate.ext_xy, at_rate.imposed, at_rate.steps) == (0.0, 0.04,
                                                                                True, 5)
    ramp = Drive.at_stress(0.3, mu=1.5)
    assert ramp.ext_xy == 0.3 and not ramp.imposed and ramp.constant
    rest = Drive.rest()
    for drive, pl, want in ((at_rate, 0.7, 0.02), (ramp, 0.7, 0.7 + 0.2), (rest, 0.7, 0.7),
                            (Drive.at_stress(0.0, 1.0), 0.25, 0.25)):
        assert drive.strain_rate(pl) == pytest.approx(want, rel=1e-15)
        assert _compiled_rate(drive, pl) == drive.strain_rate(pl)
    assert not at_rate.same_law(ramp) and at_rate.same_law(at_rate._replace(steps=NEVER))


def test_the_gpu_kernel_source_is_generated_from_the_law_and_the_sums():
    """The CUDA step's finish applies the drive's law and one term per ledger sum (a new
    sum without its device term fails at import)."""
    from epmflow.steppers import gpu

    assert list(gpu.DEVICE_SUMS) == list(SUMS)
    assert f"dt * {STRAIN_RATE_C}" in gpu._FINISH_SRC
    for i, name in enumerate(SUMS):
        assert f"floats[{i}] += {gpu.DEVICE_SUMS[name]};" in gpu._FINISH_SRC
    # the C expression is the Python law (its ternary read as Python's)
    cond, yes, no = re.fullmatch(r"\((\w+) \? (.+) : (.+)\)", STRAIN_RATE_C).groups()
    python_form = f"({yes} if {cond} else {no})"
    for imposed, pl in ((1, 0.3), (0, 0.3)):
        env = {"imposed": imposed, "imposed_rate": 0.01, "pl_rate": pl, "elastic_rate": 0.05}
        drive = Drive(0.0, 0.05, bool(imposed), 0.01, NEVER, 0.05)
        assert eval(python_form, {}, env) == drive.strain_rate(pl)  # noqa: S307


def test_close_step_writes_everything_a_step_closes():
    ledger = blank_ledger(3, n_plastic=4, step=7, strain=0.5)
    drive = Drive.at_stress(0.2, mu=2.0)
    _close(ledger, drive, 0.01, 6, 1 / 50, 0.1, 0.3, 0.04, 0.02)
    assert ledger.step[0] == 8 and ledger.n_plastic[0] == 6
    assert ledger.strain[0] == pytest.approx(0.5 + 0.01 * (0.04 + 0.1), rel=1e-15)
    sums = dict(zip(SUMS, (v[0] for v in ledger.sums), strict=True))
    assert sums == pytest.approx({"steps": 1.0, "stress_xx": 0.1, "stress_xy": 0.3,
                                  "plastic_fraction": 6 / 50, "plastic_rate": 0.04,
                                  "elastic_energy": 0.02})


@pytest.mark.parametrize("drive", [Drive.at_rate(0.03, 2.0), Drive.at_stress(0.05, 0.8)])
def test_close_drift_is_k_steps_of_the_field_under_the_drive_alone(drive):
    """k steps of sigma(q) = R + q dt e, closed at once, equal the k single closes of the
    same field (means and energies evaluated on a lattice), to round-off."""
    rng = np.random.default_rng(1)
    r = rng.normal(0.2, 0.3, (2, 40))
    mu = 2.0 if drive.imposed else 0.8
    dt, q0, k = 0.01, 5, 37
    one = blank_ledger(1, step=q0)
    for q in range(q0 + 1, q0 + k + 1):
        s = r + q * dt * np.array([drive.ext_xx, drive.ext_xy])[:, None]
        _close(one, drive, dt, 0, 1 / 40, s[0].mean(), s[1].mean(), 0.0,
               (s ** 2).sum(0).mean() / (2 * mu))
    many = blank_ledger(1, step=q0)
    e_r = (r ** 2).sum(0).mean() / (2 * mu)
    _drift(many, drive, dt, q0, k, r[0].mean(keepdims=True), r[1].mean(keepdims=True),
           np.array([e_r]), 1 / mu, 0, 1 / 40)
    assert many.step[0] == one.step[0] == q0 + k
    assert many.strain[0] == pytest.approx(one.strain[0], rel=1e-13)
    np.testing.assert_allclose([v[0] for v in many.sums], [v[0] for v in one.sums],
                               rtol=1e-12)
    t = 0.4
    assert drift_energy(e_r, r[0].mean(), r[1].mean(), drive.ext_xx, drive.ext_xy, 1 / mu,
                        t) == pytest.approx(
        ((r + t * np.array([drive.ext_xx, drive.ext_xy])[:, None]) ** 2).sum(0).mean()
        / (2 * mu), rel=1e-12)


def shear(rate=1e-3, n=16, **run):
    return epmflow.default_config().replace(
        lattice={"lx": n, "ly": n}, loading={"shear_rate": rate},
        run={"progress": False, **run})


@pytest.mark.parametrize("run", [OFF, {"thinned_max_plastic": 0, "event_driven": True}, {}],
                         ids=["dense", "jump", "thinned"])
def test_elastic_loading_energy_is_sigma_squared_over_two_mu(run):
    """From rest at imposed rate, before any block yields, every block holds mu gamma_dot t:
    the mean energy of step q is (mu gamma_dot q dt)^2 / (2 mu), summed exactly over the
    steps by every path (dense steps, jumps, thinned segments)."""
    mu, rate = 2.0, 1e-3
    cfg = shear(rate, **run).replace(material={"mu": mu})
    sim = Simulation(cfg)
    k = 3000  # sigma = 0.06 < sigma_uy: nothing can yield
    done = 0
    while done < k:
        done += sim.advance(k - done)
    q = np.arange(1, k + 1) * cfg.run.dt
    want = ((mu * rate * q) ** 2 / (2 * mu)).sum()
    got = dict(zip(SUMS, sim.totals, strict=True))
    assert got["elastic_energy"] == pytest.approx(want, rel=1e-10)
    assert got["steps"] == k and sim.state.step == k
    assert sim.state.strain == pytest.approx(rate * k * cfg.run.dt, rel=1e-12)


def test_thinned_energy_follows_the_lazy_field():
    """The thinned segment's running energy (projections, correlation table) equals the
    energy of the field it evaluates into the state, after thousands of steps with sources
    yielding and recovering."""
    sim = Simulation(shear(1e-2, 16, thinned_max_plastic=10**6))
    th = sim.stepper("thinned")
    for _ in range(20):
        sim.advance(150)  # end_call evaluates the open segment into the state
        if th.open:
            s = sim.state.stress
            exact = (s ** 2).sum(0).mean() / 2.0
            assert float(th.segment.energy[0]) == pytest.approx(exact, rel=1e-9, abs=1e-12)
    assert th.counters()["incremental_switches"] > 10


@pytest.mark.parametrize("kind", ["dense", "thinned"])
def test_recorded_energy_is_the_interval_mean(kind, tmp_path):
    """The series mean_elastic_energy of a run is, interval by interval, the mean over the
    steps of the energy density, with units and a long name; the same law on both paths."""
    run = OFF if kind == "dense" else {}
    cfg = shear(1e-2, 16, t_end=60.0, record_interval=20.0, snapshots=True, **run)
    ds = epmflow.simulate(cfg)
    e = ds["mean_elastic_energy"]
    assert e.attrs["units"] == "sigma_y^2/mu" and "energy" in e.attrs["long_name"]
    snap = ((ds["stress_xx"] ** 2 + ds["stress_xy"] ** 2) / 2).mean(("x", "y"))
    # a steady flow: the interval mean is near the instantaneous values at its ends
    assert float(e[-1]) == pytest.approx(float(snap[-1]), rel=0.25)
    assert set(SERIES) == set(SUMS) - {"steps"}
    assert {v[0] for v in SERIES.values()} <= set(ds.data_vars)


# -- the stress ramp -----------------------------------------------------------------------
def ramp(rate=0.01, n=16, **extra):
    run = extra.pop("run", {})
    return epmflow.default_config().replace(
        lattice={"lx": n, "ly": n},
        loading={"protocol": "stress_ramp", "stress_rate": rate, **extra},
        run={"progress": False, **run})


@pytest.mark.parametrize("run", [OFF, {}, {"thinned_max_plastic": 0, "event_driven": True}],
                         ids=["dense", "auto", "jump"])
def test_stress_ramp_strain_is_elastic_until_the_first_yield_then_runs_away(run):
    """While no block has yielded, gamma = Sigma / mu (the shear-rate protocol's elastic
    loading, same convention); past the yield stress the strain runs away: at Sigma = 1 it is
    an order of magnitude beyond Sigma / mu. The mean stress is the ramp at every step."""
    mu = 1.5
    sim = Simulation(ramp(0.01, run=run).replace(material={"mu": mu}))
    dt = sim.dt
    elastic_seen = False
    while sim.state.step < 10000:
        sim.advance(50)
        st = sim.state
        sigma = sim.state.step * dt * 0.01
        assert st.stress[1].mean() == pytest.approx(sigma, rel=1e-9, abs=1e-12)
        if sim.ledger.yield_count.sum() == 0:
            elastic_seen = True
            assert st.strain == pytest.approx(sigma / mu, rel=1e-11)
    assert elastic_seen
    assert sim.state.strain > 10 * 1.0 / mu


def test_stress_ramp_holds_stress_max():
    cfg = ramp(0.01, stress_max=0.3, run=OFF)
    sim = Simulation(cfg)
    sim.advance(6000)
    sim.sync_host()
    assert sim.state.stress[1].mean() == pytest.approx(0.3, rel=1e-9)
    assert sim.protocol.drive(sim.state.step).ext_xy == 0.0


def test_stress_ramp_fields_belong_to_it():
    from epmflow.config import ConfigError, load_config

    with pytest.raises(ConfigError, match="stress_rate"):
        load_config(None, ["loading.stress_rate=0.1"])  # (shear_rate does not use it)


# -- hooks declare their needs ----------------------------------------------------------------
def test_a_hook_declares_known_needs():
    from epmflow.hooks.base import StepHook

    with pytest.raises(TypeError, match="declare needs"):
        type("Undeclared", (StepHook,), {"name": "x"})
    with pytest.raises(TypeError, match="unknown needs"):
        type("Odd", (StepHook,), {"name": "x", "needs": frozenset({"telepathy"})})


def test_one_rule_decides_which_stepper_takes_which_hooks():
    """A stepper takes a protocol only if it provides every need of every hook; the rule
    reads declarations, so a hook needing what no fast path provides is declined by them."""
    from epmflow.hooks.base import NEEDS, StepHook, takes

    for cls in STEPPERS.values():
        assert cls.provides <= set(NEEDS)

    class Sources(StepHook):
        name = "sources"
        needs = frozenset({"every_step", "adds_sources"})

    class Proto:
        geometry = "periodic"

        def hook_types(self):
            return (Sources,)

    cfg = shear(1e-2, sparse_max_plastic=10**6, thinned_max_plastic=10**6, event_driven=True)
    taken = {name for name, cls in STEPPERS.items() if cls.supports(Proto(), cfg)}
    assert taken == {"dense"}
    assert takes(frozenset(NEEDS), [Sources]) and not takes(frozenset(), [Sources])
