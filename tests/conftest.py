"""Shared helpers of the test suite: the whole state of a simulation and small configurations.

Everything that reads a simulation's internals for the conformance suite
(``tests/test_conformance.py``) is in :func:`whole_state`, :func:`force_steppers` and
:func:`enable`: when the internals change (issue 21: the step ledger), these are the few places
to adapt; the tests themselves compare dicts.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass, field

import numpy as np

import epmflow
from epmflow.ledger import SUMS as TOTALS  # the step ledger's running sums, by name

__all__ = ["whole_state", "assert_states_equal", "Case", "CASES", "case", "small_config",
           "build", "force_steppers", "initial_state", "quiet_state", "enable", "OFF", "DRAWS",
           "running_sums", "TOTALS"]

# -- the worker processes (pytest-xdist, ``-n auto`` in pyproject.toml) ----------------------

MAX_WORKERS = 4
"""At most this many test processes: a test may itself start processes (the CLI, a Dask
cluster of two workers) and plan two FFT threads, so many more processes than cores only
compete for them."""


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one test process per core this process may run on (its affinity, as a
    batch allocation or ``taskset`` leaves it; :func:`epmflow.propagators.fft.available_cores`),
    at most :data:`MAX_WORKERS`."""
    from epmflow.propagators.fft import available_cores

    return max(1, min(MAX_WORKERS, available_cores()))


# -- the FFTW wisdom of a test session -----------------------------------------------------

def pytest_configure(config):
    """Each test process (each pytest-xdist worker) keeps its FFTW wisdom in a folder of its
    own (``EPMFLOW_CACHE_DIR``), started from a copy of the user's cache: the processes that
    a test starts (the CLI, Dask workers) then plan exactly as this process did and their
    results equal its runs bit for bit. With one cache for several processes planning at
    once (two workers, or other sessions on the machine), one process's plans overwrite
    another's and such comparisons differ in the last bits (src/epmflow/propagators/fft.py:
    the cache is read once per process)."""
    from epmflow.propagators import fft

    user = fft._cache_file()
    folder = tempfile.mkdtemp(prefix="epmflow-test-cache-")
    if user.exists():
        shutil.copy(user, folder)
    config._epmflow_cache = folder, os.environ.get("EPMFLOW_CACHE_DIR")
    os.environ["EPMFLOW_CACHE_DIR"] = folder


def pytest_unconfigure(config):
    folder, before = getattr(config, "_epmflow_cache", (None, None))
    if folder is None:
        return
    if before is None:
        os.environ.pop("EPMFLOW_CACHE_DIR", None)
    else:
        os.environ["EPMFLOW_CACHE_DIR"] = before
    shutil.rmtree(folder, ignore_errors=True)


# -- the state -------------------------------------------------------------------------------

DRAWS = ("clock", "pool.remaining", "pool.cursor", "rng")
"""The keys of :func:`whole_state` that record the random draws (a path that is exact in law
only draws differently, so these are where it may differ from the dense path)."""


def whole_state(sim) -> dict:
    """Everything a step closes and everything a restart needs, as a flat dict.

    Keys: the state (``stress`` (2, ly, lx), ``plastic``, ``clock``, ``step``, ``strain``,
    ``line_displacement``, ``row_shift``, ``convection_offset``), ``n_plastic``, the running
    sums ``totals.<name>`` (one per :data:`epmflow.ledger.SUMS`) and ``yields`` (3, ly),
    the pool (``pool.remaining``: the unused values in order, ``pool.cursor``), the
    generator (``rng``: ``bit_generator.state``), and ``hook.<name>.<key>`` for every array of
    every step hook's ``get_state()``. ``sim.sync_host()`` is called first (a device path keeps
    the fields elsewhere). Values are copies."""
    sim.sync_host()
    st = sim.state
    out = {
        "stress": st.stress.copy(),
        "plastic": st.plastic.copy(),
        "clock": st.clock.copy(),
        "step": int(st.step),
        "strain": float(st.strain),
        "line_displacement": np.asarray(st.line_displacement).copy(),
        "row_shift": np.asarray(st.row_shift).copy(),
        "convection_offset": float(st.convection_offset),
        "n_plastic": int(sim.n_plastic),
    }
    totals = np.asarray(sim.totals)
    for k, name in enumerate(TOTALS):
        out[f"totals.{name}"] = float(totals[k])
    out["yields"] = np.asarray(sim.yields).copy()
    out["pool.remaining"] = sim.pool.remaining.copy()
    out["pool.cursor"] = int(sim.pool.cursor[0])
    out["rng"] = _plain(sim.rng.bit_generator.state)
    for hook in sim.hooks:
        saved = hook.get_state() or {}
        for key, value in saved.items():
            out[f"hook.{hook.name}.{key}"] = np.asarray(value).copy()
    return out


def running_sums(state: dict) -> dict:
    """The running sums of a :func:`whole_state` dict, by their ``TOTALS`` name."""
    return {name: state[f"totals.{name}"] for name in TOTALS}


def _plain(obj):
    """A generator state with its arrays as tuples (compared with ``==``)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return tuple(obj.ravel().tolist())
    return obj


def _is_exact(value) -> bool:
    if isinstance(value, (bool, int, np.integer, dict, tuple, str)):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "biu"
    return False


def assert_states_equal(a: dict, b: dict, rtol: float = 1e-12, atol: float = 1e-12,
                        exact=("pool.remaining", "totals.steps"), skip=(),
                        what: str = "") -> None:
    """Compare two :func:`whole_state` dicts key by key; fail naming the first key that
    differs (in the order of ``a``).

    Integers, integer arrays and the generator's state are compared exactly, and so are the
    keys in ``exact`` (floats that are copies, not results of arithmetic); the other floats
    to ``rtol`` / ``atol`` (``numpy.isclose``). Keys in ``skip`` are left out (a path that
    does not maintain them: say why where you skip)."""
    skip = set(skip)
    ka = [k for k in a if k not in skip]
    kb = {k for k in b if k not in skip}
    missing = [k for k in ka if k not in kb] + sorted(kb - set(ka))
    assert not missing, f"{what}: keys in only one state: {missing}"
    for key in ka:
        x, y = a[key], b[key]
        if key in exact or _is_exact(x) or _is_exact(y):
            if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
                x, y = np.asarray(x), np.asarray(y)
                ok = x.shape == y.shape and np.array_equal(x, y)
            else:
                ok = x == y
            if not ok:
                raise AssertionError(f"{what}: {key} differs (exact): {_show(x, y)}")
            continue
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if x.shape != y.shape:
            raise AssertionError(f"{what}: {key} has shapes {x.shape} and {y.shape}")
        close = np.isclose(x, y, rtol=rtol, atol=atol)
        if not close.all():
            where = np.argwhere(~close)[0] if x.ndim else ()
            xi, yi = x[tuple(where)], y[tuple(where)]
            raise AssertionError(f"{what}: {key} differs at {tuple(int(i) for i in where)}: "
                                 f"{xi!r} vs {yi!r} (diff {xi - yi:.3g}; rtol {rtol:g}, "
                                 f"atol {atol:g}; {int((~close).sum())} of {close.size})")


def _show(x, y) -> str:
    if isinstance(x, np.ndarray):
        if x.shape != y.shape:
            return f"shapes {x.shape} and {y.shape}"
        idx = np.argwhere(x != y)
        first = tuple(int(i) for i in idx[0]) if idx.size else ()
        return f"{len(idx)} entries, first at {first}: {x[first]!r} vs {y[first]!r}"
    if isinstance(x, dict):
        return "generator states differ"
    return f"{x!r} vs {y!r}"


# -- steppers --------------------------------------------------------------------------------

OFF = {"sparse_max_plastic": 0, "thinned_max_plastic": 0, "event_driven": False}
"""``[run]`` knobs that leave the dense stepper alone (the reference)."""

_ENABLE = {"thinned": {"thinned_max_plastic": 10**6},
           "jump": {"event_driven": True, "thinned_max_plastic": 0},
           "sparse": {"sparse_max_plastic": 10**6},
           "gpu": {"backend": "gpu"},
           "dense": {}}


def enable(name: str) -> dict:
    """The ``[run]`` knobs under which the stepper ``name`` is asked at all (every other
    optional path off). KeyError for a stepper this helper does not know: add it here."""
    return {**OFF, **_ENABLE[name]}


def force_steppers(sim, name: str):
    """Step ``sim`` with stepper ``name`` first and dense as the fallback. ``"gpu"`` is the
    GPU engine's NumPy twin (:class:`epmflow.steppers.gpu.ArrayEngine` on numpy) alone: it
    always takes the dense step itself."""
    if name == "gpu":
        from epmflow.steppers.gpu import ArrayEngine

        sim.use_steppers(ArrayEngine(sim, np))
    elif name == "dense":
        sim.use_steppers("dense")
    else:
        sim.use_steppers(name, "dense")
    return sim


def build(config, stepper: str = "dense", state=None, snapshot=None):
    """A :class:`~epmflow.simulation.Simulation` of ``config`` (from a copy of ``state`` or a
    ``snapshot`` if given) stepped by ``stepper``, then dense; the ``[run]`` knobs of
    :func:`enable` (they set the stepper's plastic-block limits)."""
    cfg = config.replace(run=enable(stepper if stepper != "gpu" else "dense"))
    sim = epmflow.Simulation(cfg, state=None if state is None else state.copy(), snapshot=snapshot)
    return force_steppers(sim, stepper)


# -- small configurations, one or more per protocol ------------------------------------------

@dataclass(frozen=True)
class Case:
    """A small configuration of one protocol and how long to run it.

    Attributes
    ----------
    id : str
        The test id.
    protocol : str
        ``[loading] protocol``.
    tables : dict
        Tables replacing those of the protocol's default configuration.
    steps : int
        Steps for a comparison run (a few hundred to a few thousand: milliseconds each).
    """

    id: str
    protocol: str
    tables: dict = field(default_factory=dict)
    steps: int = 1500
    start: tuple | None = None  # (mean sigma_xy, spread, seed) of a drawn start: quiet_state

    @property
    def convection(self) -> bool:
        return bool(self.tables.get("convection", {}).get("enabled", False))

    @property
    def geometry(self) -> str:
        return "channel" if self.protocol in ("channel", "couette", "couette_cell") \
            else "periodic"


def _shear(protocol: str, conv: bool, loading: dict, steps: int = 1500, start=None,
           suffix: str = "", **tables) -> Case:
    name = protocol + suffix + ("+convection" if conv else "")
    tables = {"lattice": {"lx": 16, "ly": 16, "refine": 2},
              "loading": {"protocol": protocol, **loading},
              "convection": {"enabled": conv, "offset_interval": 2.0}, **tables}
    return Case(name, protocol, tables, steps, start)


def _channel(name: str, protocol: str, loading: dict, walls: str, ly: int, noise=False,
             steps: int = 1200, **tables) -> Case:
    channel = {"walls": walls, "transient": 0.5, "shear_rate_window": 0.5}
    if noise:
        channel.update(noise_fraction=1 / 4, noise_amplitude=4.5, noise_reshuffle_interval=3.0)
    tables = {"lattice": {"lx": 32, "ly": ly, "refine": 2},
              "loading": {"protocol": protocol, **loading}, "channel": channel,
              "convection": {"enabled": True, "offset_interval": 2.0}, **tables}
    return Case(name, protocol, tables, steps)


CASES: list[Case] = []
for _conv in (False, True):
    CASES += [
        _shear("shear_rate", _conv, {"shear_rate": 0.05}),
        _shear("shear_stress", _conv, {"shear_stress": 0.5}),
        # creep from stresses around 0.1 (a few blocks above sigma_uy = 0.17): quiet stretches
        # with no plastic block, where the event-driven jumps apply
        _shear("shear_stress", _conv, {"shear_stress": 0.1}, steps=3000, start=(0.1, 0.06, 4),
               suffix="-quiet"),
        _shear("oscillatory", _conv, {"strain_amplitude": 1.0, "angular_frequency": 2.0},
               oscillatory={"samples_per_cycle": 16, "transient_cycles": 0.0}),
        _shear("startup", _conv, {"shear_rate": 0.2}, startup={"waiting_time": 3.0}),
        # a pre-shear shorter than MIN_STRETCH steps, then rest: the paths that assume a
        # constant drive take the relaxation, under Sigma_ext_dot = 0
        _shear("relaxation", _conv, {"shear_rate": 0.5}, steps=2000,
               relaxation={"preshear_strain": 1.0, "sample_interval": 1.0}),
    ]
    # a ramp to 0.55, then held
    CASES.append(_shear("stress_ramp", _conv, {"stress_rate": 0.2, "stress_max": 0.55}))
CASES += [
    _channel("channel-boundary", "channel", {"wall_stress": 0.7}, "boundary", 12),
    _channel("channel-centre", "channel", {"wall_stress": 0.7}, "centre", 12),
    _channel("channel-centre+wallnoise", "channel", {"wall_stress": 0.6}, "centre", 12,
             noise=True),
    _channel("couette", "couette", {"wall_velocity": 0.5}, "boundary", 10),
    # the wide-gap Couette cell: its profile's uniform part imposed, the inner wall free
    # (torque) or moved at V (rotation rate, the amplitude a hook state)
    _channel("couette_cell-torque", "couette_cell", {"wall_stress": 0.7}, "boundary", 10,
             couette_cell={"inner_radius": 10.0}),
    _channel("couette_cell-rate-centre", "couette_cell", {"wall_velocity": 0.5}, "centre", 11,
             couette_cell={"inner_radius": 10.0}),
]
"""Every protocol of :data:`epmflow.protocols.PROTOCOLS`: simple shear with and without
convection, the channel with both wall placements (and wall noise), plane Couette flow, the
Couette cell under torque and under rotation-rate control."""


def case(case_id: str) -> Case:
    for c in CASES:
        if c.id == case_id:
            return c
    raise KeyError(case_id)


def initial_state(c: Case | str, config):
    """The case's initial state (None: the protocol's own, from the run's generator)."""
    c = case(c) if isinstance(c, str) else c
    if c.start is None:
        return None
    mean, spread, seed = c.start
    return quiet_state(config, mean, spread, seed)


def quiet_state(config, mean_xy: float, spread: float, seed: int,
                plastic_fraction: float = 0.0):
    """All elastic, ``sigma_xy ~ N(mean_xy, spread)``, ``sigma_xx ~ N(0, spread)``, fresh
    clocks, all from ``default_rng(seed)`` (not the run's generator); with
    ``plastic_fraction``, that fraction of the blocks plastic (drawn after the clocks), as in
    a flowing state."""
    from epmflow.dynamics import State

    ly, lx = config.lattice.ly, config.lattice.lx
    rng = np.random.default_rng(seed)
    stress = np.stack([spread * rng.standard_normal((ly, lx)),
                       mean_xy + spread * rng.standard_normal((ly, lx))])
    stress[1] += mean_xy - stress[1].mean()  # the mean exactly (creep holds it)
    clock = rng.standard_exponential((ly, lx))
    plastic = np.zeros((ly, lx), dtype=np.uint8)
    if plastic_fraction:
        plastic[...] = rng.random((ly, lx)) < plastic_fraction
    return State(stress=stress, plastic=plastic, clock=clock, line_displacement=np.zeros(ly),
                 row_shift=np.zeros(ly, dtype=np.int64))


def small_config(c: Case | str, seed: int = 1, **run):
    """The configuration of a :class:`Case` (or its id): the protocol's default, the case's
    tables, ``[run]`` with ``progress = false``, ``seed`` and the dense knobs (:data:`OFF`),
    then ``run``."""
    c = case(c) if isinstance(c, str) else c
    base = epmflow.default_config("channel" if c.geometry == "channel" else "default")
    return base.replace(**c.tables, run={"progress": False, "seed": seed, **OFF, **run})
