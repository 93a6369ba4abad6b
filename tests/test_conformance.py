"""Conformance: every stepping path x every protocol it supports, against the dense step.

The steppers (:data:`epmflow.steppers.STEPPERS`) all take steps of one Markov chain; what
each must reproduce of the dense stepper's run is declared here (:data:`EXACTNESS`) from the
claims of their docstrings:

* ``dense``: the reference.
* ``sparse`` (real-space columns) and ``gpu`` (its NumPy twin, ``ArrayEngine(sim, numpy)``):
  the dense trajectory to round-off over the whole state (:func:`conftest.whole_state`: the
  fields, step, strain, plastic count, running sums, convection, the hooks' sums, the pool and
  the generator). The GPU path does not maintain the per-row yield-angle sums (``yields``:
  read by the channel's hook only, which it never runs): exact for the state and the
  :data:`~epmflow.ledger.SUMS`, not for ``yields``.
* ``jump`` (event-driven): the dense trajectory to round-off where every jump is taken under
  ``Sigma_ext_dot = 0`` (constant rates: creep, the rest of a relaxation); under an imposed
  rate it integrates the rates exactly where the dense step takes a Riemann sum: the same law.
* ``thinned``: the same law (other draws). Checked in law against dense (steady stress,
  plastic fraction, creep rate over seeds), to round-off where no random draw is involved (the
  elastic loading before any block can yield), and by exact bookkeeping identities.

On every path, exact identities of the bookkeeping hold: the step count in the sums equals the
state's, the strain is the integral of the rate the drive defines (imposed: ``sum dt *
rate``; otherwise ``dt * sum plastic_rate``), the mean stress follows the strain
(``Delta <sigma_xy> = mu (strain - dt sum plastic_rate)`` under strain control, constant under
stress control), and the running sums are the sums of the per-step lattice means.

Mutants that these tests kill (docs/conformance.md): a 1 % strain error in any one stepper, a
running sum off by one step, a hook accepted by a stepper that cannot run it, convection
skipped in one path. Each test says in one comment line what it would catch.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

import epmflow
from conftest import (
    CASES,
    TOTALS,
    Case,
    assert_states_equal,
    build,
    case,
    enable,
    initial_state,
    running_sums,
    small_config,
    whole_state,
)
from epmflow.analysis.flowcurve import batch_sem
from epmflow.config import ConfigError
from epmflow.protocols import PROTOCOLS, build_protocol
from epmflow.steppers import MIN_STRETCH, STEPPERS
from epmflow.steppers.gpu import XP_ENV

# What each stepper reproduces of the dense run: "trajectory" (to round-off, whole state),
# "law", or "ext0" (trajectory where its steps are under Sigma_ext_dot = 0, else law).
EXACTNESS = {"dense": "trajectory", "sparse": "trajectory", "gpu": "trajectory",
             "jump": "ext0", "thinned": "law"}
# Keys of the whole state a trajectory-exact path does not maintain (and why).
NOT_KEPT = {"gpu": ("yields",)}  # the engine keeps no per-row yield angles (module docstring)
# The step hooks each stepper can take: "calls" (runs hook.before/after_update every step)
# or "inside" (does the hook's work in its own kernel).
TAKES = {"dense": {"channel": "calls", "convection": "calls", "wallnoise": "calls"},
         "sparse": {"channel": "calls", "convection": "calls"},
         "thinned": {"convection": "inside"},
         "jump": {}, "gpu": {}}
CHUNKS = (1, 7, 120)  # then the rest: calls of several sizes (drive changes inside them)


@pytest.fixture(autouse=True)
def numpy_gpu(monkeypatch):
    monkeypatch.setenv(XP_ENV, "numpy")  # backend = "gpu" builds the engine on NumPy


def applies(name: str, c: Case) -> bool:
    """Whether stepper ``name``, switched on, would be used for case ``c`` (``supports``;
    the GPU stepper refuses what it cannot run when the simulation is built)."""
    cfg = small_config(c, **enable(name))
    if not STEPPERS[name].supports(build_protocol(cfg), cfg):
        return False
    if name == "gpu":
        from epmflow import Simulation

        old = os.environ.get(XP_ENV)
        os.environ[XP_ENV] = "numpy"
        try:
            Simulation(cfg)
        except ConfigError:
            return False
        finally:
            if old is None:
                del os.environ[XP_ENV]
            else:
                os.environ[XP_ENV] = old
    return True


def ext_steps(c: Case, steps: int) -> bool:
    """Whether a constant-drive path may take a step of ``c`` under Sigma_ext_dot != 0 (a
    drive with ext != 0 lasting at least MIN_STRETCH steps) within ``steps``."""
    proto = build_protocol(small_config(c))
    return any(d.ext_xy != 0.0 and d.steps >= MIN_STRETCH
               for d in (proto.drive(s) for s in range(steps)))


def exact_for(name: str, c: Case) -> bool:
    kind = EXACTNESS[name]
    return kind == "trajectory" or (kind == "ext0" and not ext_steps(c, c.steps))


PAIRS = [(name, c) for name in STEPPERS for c in CASES if applies(name, c)]
EXACT_PAIRS = [(n, c) for n, c in PAIRS if n != "dense" and exact_for(n, c)]
LAW_PAIRS = [(n, c) for n, c in PAIRS if not exact_for(n, c)]
# Exact pairs in which the stepper never wants the state (the comparison would be empty):
# drives that change every step are left to dense and sparse; a relaxation that never goes
# quiet within its steps leaves the jumps nothing to do.
IDLE = {("thinned", "oscillatory"), ("jump", "oscillatory"), ("jump", "relaxation")}


def ids(pairs):
    return [f"{n}-{c.id}" for n, c in pairs]


def run_chunks(sim, steps: int, chunks=CHUNKS) -> None:
    done = 0
    for k in chunks:
        done += sim.advance(min(k, steps - done))
    sim.advance(steps - done)
    assert sim.state.step == steps


def start(c: Case, stepper: str, seed: int = 1, **run):
    cfg = small_config(c, seed=seed, **run)
    return build(cfg, stepper, state=initial_state(c, cfg))


# -- coverage of the registries ------------------------------------------------------------
def test_every_protocol_and_every_stepper_is_covered():
    # catches: a protocol or a stepper added to a registry without a conformance case or a
    # declaration of what it reproduces and which hooks it can take
    assert set(PROTOCOLS) <= {c.protocol for c in CASES}
    assert set(STEPPERS) == set(EXACTNESS) == set(TAKES)
    for name in STEPPERS:
        assert any(n == name for n, _ in PAIRS), f"{name} applies to no case"
    for c in CASES:
        assert ("dense", c) in PAIRS  # the reference applies everywhere on the CPU
    assert {c.protocol for c in CASES if c.convection} >= {
        p for p, cls in PROTOCOLS.items() if cls.geometry == "periodic"}


# -- exact paths: the whole state ------------------------------------------------------------
@pytest.mark.parametrize(("name", "c"), EXACT_PAIRS, ids=ids(EXACT_PAIRS))
def test_exact_paths_match_dense_over_the_whole_state(name, c):
    # catches: any difference of an exact path from the dense step in the stresses, switches,
    # clocks, strain (a 1 % strain error), step count, running sums, convection, the hooks'
    # sums, or the generator's use; compared in mid-run and at the end
    ref, other = start(c, "dense"), start(c, name)
    half = c.steps // 2
    for sim in (ref, other):
        run_chunks(sim, half)
    skip = NOT_KEPT.get(name, ())
    assert_states_equal(whole_state(other), whole_state(ref), rtol=1e-10, atol=1e-10,
                        skip=skip, what=f"{name} at step {half}")
    for sim in (ref, other):
        sim.advance(c.steps - half)
    assert_states_equal(whole_state(other), whole_state(ref), rtol=1e-10, atol=1e-10,
                        skip=skip, what=f"{name} at step {c.steps}")
    taken = other.path_steps[name]
    if (name, c.protocol) in IDLE:
        assert taken == 0, f"{name} now takes steps of {c.id}: move it out of IDLE"
    else:
        assert taken > 0, f"{name} took no step of {c.id}: the comparison is empty"
    assert ref.n_plastic > 0 or c.id.startswith("shear_stress-quiet")  # a flowing run


# -- identities of the bookkeeping, on every path -------------------------------------------
def drive_integrals(sim, steps: int) -> dict:
    """Sums over the first ``steps`` steps of the drive: ``dt * imposed rate`` (None where
    the rate is not imposed) and ``dt * Sigma_ext_dot`` (xx, xy)."""
    proto = sim.protocol
    drives = [proto.drive(s) for s in range(steps)]
    imposed = [d.imposed for d in drives]
    assert all(imposed) or not any(imposed)  # (no protocol switches control today)
    return {"strain": sum(sim.dt * d.imposed_rate for d in drives) if all(imposed) else None,
            "ext_xx": sum(sim.dt * d.ext_xx for d in drives),
            "ext_xy": sum(sim.dt * d.ext_xy for d in drives)}


@pytest.mark.parametrize(("name", "c"), PAIRS, ids=ids(PAIRS))
def test_bookkeeping_identities_hold_on_every_path(name, c):
    # catches: a strain law off on one path (1.01 * rate or 1.01 * plastic rate), a step
    # count or a plastic count the sums or the state lose, a mean stress that does not follow
    # the drive and the plastic strain
    sim = start(c, name)
    st0 = whole_state(sim)
    run_chunks(sim, c.steps)
    s = whole_state(sim)
    sums = running_sums(s)
    assert s["step"] == c.steps
    assert sums["steps"] == s["step"]
    assert s["n_plastic"] == int(s["plastic"].sum())
    drive = drive_integrals(sim, c.steps)
    mu = sim.material.mu
    plastic_strain = sim.dt * sums["plastic_rate"]
    if drive["strain"] is not None:  # the imposed strain, whatever the path
        assert s["strain"] == pytest.approx(drive["strain"], rel=1e-12, abs=1e-13)
    else:  # the plastic strain plus the elastic strain of the stress drive (0 today)
        assert s["strain"] == pytest.approx(plastic_strain + drive["ext_xy"] / mu, rel=1e-11,
                                            abs=1e-13)
        assert abs(s["strain"]) > 1e-3 or c.id.startswith("shear_stress-quiet")
    if c.geometry == "periodic":  # the lattice mean of G * s: -<s> (G(0) = -1) or 0
        d_xy = s["stress"][1].mean() - st0["stress"][1].mean()
        d_xx = s["stress"][0].mean() - st0["stress"][0].mean()
        if sim.protocol.mean_mode == "strain":
            assert d_xy == pytest.approx(drive["ext_xy"] - mu * plastic_strain, abs=1e-9)
        else:
            assert d_xy == pytest.approx(drive["ext_xy"], abs=1e-9)
            assert d_xx == pytest.approx(drive["ext_xx"], abs=1e-9)


def step_means(sim) -> dict:
    """Per running sum (:data:`~epmflow.ledger.SUMS` name): what one step adds to it, as
    a function ``(before, after) -> float`` of the lattice means before and after the step."""
    m = sim.material
    known = {"steps": lambda b, a: 1.0,
             "stress_xx": lambda b, a: a["xx"],  # <sigma_xx> after the step
             "stress_xy": lambda b, a: a["xy"],
             "plastic_fraction": lambda b, a: a["n"],  # after the switches
             "plastic_rate": lambda b, a: b["nxy"] / (m.mu * m.tau),  # start of the step
             "elastic_energy": lambda b, a: a["s2"] / (2.0 * m.mu)}  # <|sigma|^2> / 2 mu
    return {k: f for k, f in known.items() if k in TOTALS} | {
        k: None for k in TOTALS if k not in known}


def lattice_means(sim) -> dict:
    s = whole_state(sim)
    p, st = s["plastic"], s["stress"]
    return {"xx": st[0].mean(), "xy": st[1].mean(), "n": p.sum() / p.size,
            "nxy": (p * st[1]).sum() / p.size, "s2": (st[0] ** 2 + st[1] ** 2).mean()}


REPLAY_STEPS = 600


@pytest.mark.parametrize(("name", "c"), PAIRS, ids=ids(PAIRS))
def test_running_sums_are_the_sums_of_the_step_means(name, c):
    # catches: a running sum off by one step or one term (a mean before instead of after the
    # step, a step counted twice, a skipped stretch summed one step short), on any path;
    # and, for the paths whose trajectory does not depend on how a run is cut into calls,
    # a multi-step stretch (jumps, thinned skips) whose sums differ from step-by-step ones
    one = start(c, name)
    adds = step_means(one)
    unknown = [k for k, f in adds.items() if f is None]
    assert not unknown, f"running sums without a per-step term in step_means: {unknown}"
    expected = dict.fromkeys(TOTALS, 0.0)
    for _ in range(REPLAY_STEPS):
        before = lattice_means(one)
        assert one.advance(1) == 1
        after = lattice_means(one)
        for key, add in adds.items():
            expected[key] += add(before, after)
    s = whole_state(one)
    sums = running_sums(s)
    for key in TOTALS:
        assert sums[key] == pytest.approx(expected[key], rel=1e-10, abs=1e-10), key
    if name != "jump":  # (a jump cut by a call differs from the whole at round-off: law)
        whole = start(c, name)
        run_chunks(whole, REPLAY_STEPS, chunks=(3, 250))
        assert_states_equal(whole_state(whole), s, rtol=1e-10, atol=1e-10,
                            what=f"{name}: one call per step against a few calls")


# -- law-exact paths -----------------------------------------------------------------------
def pre_yield(c: Case):
    """Case ``c`` with sigma_uy = 0.9 (no block has a rate below it), and the steps while
    every block stays below 0.85 (the drive's strain added to the largest initial stress):
    those steps are deterministic (no switch, no draw)."""
    cfg = small_config(c).replace(material={"sigma_uy": 0.9})
    proto = build_protocol(cfg)
    st = initial_state(c, cfg)
    stress = proto.initial_stress() if st is None else st.stress
    peak = float(np.hypot(stress[0], stress[1]).max())
    load, steps = 0.0, 0
    while steps < c.steps:
        nxt = load + cfg.run.dt * proto.drive(steps).ext_xy
        if peak + abs(nxt) > 0.85:
            break
        load, steps = nxt, steps + 1
    return cfg, st, steps


PERIODIC_PAIRS = [(n, c) for n, c in PAIRS if c.geometry == "periodic" and n != "dense"]


@pytest.mark.parametrize(("name", "c"), PERIODIC_PAIRS, ids=ids(PERIODIC_PAIRS))
def test_every_path_is_exact_while_no_block_can_yield(name, c):
    # catches: a drive, strain law, running sum (over long skipped stretches and jumps under
    # Sigma_ext_dot != 0) or convection (line displacements, row shifts, the common offset)
    # that differs from the dense step on a law-exact path, where no random draw intervenes
    cfg, st, steps = pre_yield(c)
    assert steps >= 40  # (oscillatory: a quarter of the way up the first half-cycle)
    ref, other = build(cfg, "dense", state=st), build(cfg, name, state=st)
    clocks = ref.state.clock.copy()
    for sim in (ref, other):
        run_chunks(sim, steps, chunks=(5, 60))
    a, b = whole_state(other), whole_state(ref)
    assert b["n_plastic"] == 0  # the premise: nothing yielded, no clock ran down (rows may
    np.testing.assert_array_equal(np.sort(b["clock"]), np.sort(clocks))  # have shifted)
    assert_states_equal(a, b, rtol=1e-11, atol=1e-11, skip=NOT_KEPT.get(name, ()),
                        what=f"{name}, elastic loading")
    if c.convection and b["strain"] > 0.3:  # rows have moved: convection was exercised
        assert np.abs(b["row_shift"]).sum() > 0
        assert np.abs(b["line_displacement"]).max() > 1.0


def window_means(sim, windows: int, steps: int) -> np.ndarray:
    """Per window of ``steps`` steps: <sigma_xy>, plastic fraction, strain rate."""
    out = []
    for _ in range(windows):
        t0 = sim.totals.copy()
        g0 = sim.state.strain
        sim.advance(steps)
        d = sim.totals - t0
        out.append([d[2] / d[0], d[3] / d[0], (sim.state.strain - g0) / (steps * sim.dt)])
    return np.array(out)


LAW_CASES = [("shear_rate", (0, 1)), ("shear_stress", (1, 2))]


@pytest.mark.parametrize(("case_id", "cols"), LAW_CASES, ids=[c[0] for c in LAW_CASES])
def test_thinned_steps_give_the_dense_steady_state(case_id, cols):
    # catches: thinned steps with the wrong physics (a wrong bound or acceptance, a lost
    # source, a wrong strain rate under creep): steady <sigma_xy> and plastic fraction at
    # imposed rate, plastic fraction and strain rate at imposed stress, against dense steps
    # within 4 combined standard errors, 4 seeds x 8 windows. (The event-driven jumps' law is
    # checked at a low rate, where they take a good share of the steps, in test_steppers.py.)
    name = "thinned"
    c = case(case_id)
    res = {}
    for path in ("dense", name):
        rows = []
        for seed in range(4):
            sim = build(small_config(c, seed=seed), path)
            sim.advance(2000)
            rows.append(window_means(sim, 8, 500))
            if path != "dense":
                assert sim.path_steps[name] > 0.1 * sim.state.step
        res[path] = np.concatenate(rows)
    for col in cols:
        (m1, e1), (m2, e2) = batch_sem(res[name][:, col]), batch_sem(res["dense"][:, col])
        assert abs(m1 - m2) < 4 * np.hypot(e1, e2), (name, case_id, col, m1, e1, m2, e2)


# -- hooks: only the steppers that can run them --------------------------------------------
ALL_PAIRS = [(n, c) for n in STEPPERS for c in CASES]


@pytest.mark.parametrize(("name", "c"), ALL_PAIRS, ids=ids(ALL_PAIRS))
def test_hooks_are_accepted_only_by_steppers_that_can_run_them(name, c):
    # catches: a stepper whose supports() accepts a protocol whose step hooks it cannot run
    # (the channel's hook or wall noise on thinned / jump / gpu steps), or declines one it
    # can (the sparse step in the channel); and, run, a hook it accepts but does not call
    cfg = small_config(c, **enable(name))
    hooks = set(build_protocol(cfg).step_hook_names())
    can = hooks <= set(TAKES[name])
    assert applies(name, c) == can, (name, c.id, sorted(hooks))
    if not (can and hooks) or name == "gpu":
        return
    sim = start(c, name, **enable(name))  # the steppers the simulation picks itself
    assert [s.name for s in sim.steppers][-1] == "dense"
    calls = {h.name: 0 for h in sim.hooks}
    for h in sim.hooks:
        def counted(drive, h=h, inner=h.after_update):
            calls[h.name] += 1
            inner(drive)
        h.after_update = counted
    sim.advance(c.steps)
    steps = sim.path_steps
    assert (steps[name] > 0) != ((name, c.protocol) in IDLE)
    for hook in sim.hooks:
        how = {s.name: TAKES[s.name].get(hook.name) for s in sim.steppers}
        by_calls = sum(steps[n] for n, h in how.items() if h == "calls")
        inside = sum(steps[n] for n, h in how.items() if h == "inside")
        assert calls[hook.name] == by_calls, hook.name  # every step it is declared to run
        assert by_calls + inside == sim.state.step == c.steps, hook.name


# -- the switch that forces the dense steps ------------------------------------------------
@pytest.mark.parametrize("c", CASES, ids=[c.id for c in CASES])
def test_both_plastic_limits_at_zero_force_the_dense_stepper(c):
    # catches: a fast path (sparse columns between walls, a future channel path) that ignores
    # the one switch that keeps every protocol on the dense steps: run.sparse_max_plastic =
    # run.thinned_max_plastic = 0 (issue 25's names)
    sim = epmflow.Simulation(small_config(c).replace(
        run={"sparse_max_plastic": 0, "thinned_max_plastic": 0}))
    assert [s.name for s in sim.steppers] == ["dense"]
    assert sim.advance(40) == 40 and sim.path_steps["dense"] == 40
