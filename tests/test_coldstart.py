"""The first run: one line "compiling kernels, first run only" on stderr while numba compiles,
nothing when its on-disk cache is warm (issue 25, item 2)."""

import gc
import os
import subprocess
import sys
import textwrap
import uuid

import numba
import pytest
from typer.testing import CliRunner

import epmflow.api
import epmflow.cli
from epmflow.cli import app
from epmflow.dynamics import COMPILING_MESSAGE, notify_compiling

TINY = ["--set", "lattice.lx=8", "--set", "lattice.ly=8", "--set", "run.t_end=2",
        "--set", "run.record_interval=1",
        "--no-progress"]


def _probe(module: str, path=None):
    """A fresh Python function ``f(x) = x + 1`` whose ``__module__`` is ``module`` (its
    code from the file ``path`` if given, so that numba can cache it there)."""
    src = "def f(x):\n    return x + 1\n"
    filename = "<probe>"
    if path is not None:
        path.write_text(src)
        filename = str(path)
    namespace = {"__name__": module}
    exec(compile(src, filename, "exec"), namespace)
    return namespace["f"]


def test_notice_fires_once_on_compile_not_on_cache_load(tmp_path):
    calls = []
    remove = notify_compiling(lambda: calls.append(1))
    try:
        numba.njit(_probe("other_package.mod"))(1)  # not epmflow's: ignored
        assert calls == []
        name = f"epmflow._probe_{uuid.uuid4().hex}"
        # (kept, as a module keeps its kernels: numba finds a cached function's environment
        # through a live dispatcher, and this probe's module cannot be imported)
        first = numba.njit(cache=True)(_probe(name, tmp_path / "probe.py"))
        first(1)  # cold: compiled
        assert calls == [1]
        numba.njit(_probe(name))(2.5)  # a second compile: the notice was given once
        assert calls == [1]
    finally:
        remove()
    calls2 = []
    remove = notify_compiling(lambda: calls2.append(1))
    try:
        # the same function again, a new dispatcher: loaded from numba's disk cache
        gc.collect()  # (whenever the collector runs, the first dispatcher is still alive)
        f = numba.njit(cache=True)(_probe(name, tmp_path / "probe.py"))
        assert f(1) == 2 and f.stats.cache_hits and calls2 == []
    finally:
        remove()
    del first


def test_cli_prints_the_line_on_stderr_only_while_compiling(tmp_path, monkeypatch):
    real = epmflow.api.simulate
    compile_now = []

    def simulate(*args, **kwargs):  # a kernel compiled during the command, when asked
        if compile_now:
            numba.njit(_probe(f"epmflow._probe_{uuid.uuid4().hex}"))(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(epmflow.api, "simulate", simulate)
    runner = CliRunner()  # (stdout and stderr apart)

    def invoke(name):  # one command, as in a process of its own: its own notice
        monkeypatch.setattr(epmflow.cli, "_NOTICE", None)
        try:
            res = runner.invoke(app, ["run", "-o", str(tmp_path / name), *TINY])
        finally:
            if epmflow.cli._NOTICE is not None:
                epmflow.cli._NOTICE()  # (removed: the next command installs its own)
        assert res.exit_code == 0, res.output
        return res

    invoke("a.nc")  # (its kernels now in memory: nothing left to compile)
    warm = invoke("b.nc")
    assert COMPILING_MESSAGE not in warm.stderr + warm.stdout
    compile_now.append(1)
    cold = invoke("c.nc")
    assert cold.stderr.splitlines().count(COMPILING_MESSAGE) == 1
    assert COMPILING_MESSAGE not in cold.stdout


@pytest.mark.slow
def test_cold_cache_run_prints_the_line_warm_run_does_not(tmp_path):
    """Whole processes with an empty numba cache, then the same cache warm (a full cold
    compile: about a minute)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
           "EPMFLOW_CACHE_DIR": str(tmp_path / "epmflow")}
    cmd = [sys.executable, "-m", "epmflow.cli", "run", *TINY]
    cold = subprocess.run([*cmd, "-o", str(tmp_path / "a.nc")], env=env, capture_output=True,
                          text=True)
    assert cold.returncode == 0, cold.stderr
    assert cold.stderr.splitlines().count(COMPILING_MESSAGE) == 1
    assert COMPILING_MESSAGE not in cold.stdout
    warm = subprocess.run([*cmd, "-o", str(tmp_path / "b.nc")], env=env, capture_output=True,
                          text=True)
    assert warm.returncode == 0, warm.stderr
    assert COMPILING_MESSAGE not in warm.stderr + warm.stdout, textwrap.shorten(
        warm.stderr, 300)


def test_a_run_compiles_only_the_paths_it_uses():
    """The dense and sparse steppers compile their update on their first step: a run that
    the thinned path steps throughout never compiles it."""
    import epmflow

    cfg = epmflow.default_config().replace(lattice={"lx": 16, "ly": 16},
                                           run={"t_end": 5.0, "progress": False,
                                                "auto_after_updates": 0})
    sim = epmflow.Simulation(cfg)
    sim.advance(500)
    by_name = {s.name: s for s in sim.steppers}
    assert by_name["thinned"].steps == 500 and by_name["dense"].steps == 0
    assert by_name["dense"]._update is None and by_name["sparse"]._update is None
    sim.use_steppers(by_name["dense"])
    assert sim.advance(3) == 3 and by_name["dense"]._update is not None


@pytest.mark.parametrize(("n", "start"), [(16, 2000), (64, 245)])
def test_a_short_run_steps_densely_and_builds_no_event_path(n, start):
    """By default the automatic sparse and thinned paths wait for the run's first
    ``run.auto_after_steps`` steps (2000) or ``run.auto_after_updates`` site updates (10^6:
    245 steps at 64 x 64), whichever come first: a 16 x 16, 10 tau run (the first run of the
    cold-start benchmark, 1000 steps) is dense throughout and never builds the thinned
    segment, its kernels or the sparse update. A longer run takes the thinned path from that
    step on, not before; an explicit setting from the first step."""
    import epmflow

    cfg = epmflow.default_config().replace(lattice={"lx": n, "ly": n},
                                           loading={"shear_rate": 1e-3},
                                           run={"t_end": 60.0, "progress": False})
    sim = epmflow.Simulation(cfg)
    by_name = {s.name: s for s in sim.steppers}
    thinned, sparse = by_name["thinned"], by_name["sparse"]
    if n == 16:
        assert sim.advance(1000) == 1000 and sim.path_steps["dense"] == 1000
        assert thinned._seg is None and thinned._kernels is None and sparse._update is None
    sim.advance(start - 1 - sim.state.step)  # the last step before the automatic paths
    assert sim.path_steps["dense"] == start - 1 and thinned.steps == sparse.steps == 0
    sim.advance(2000)
    assert thinned.steps > 1000  # (at rate 1e-3 the thinned path takes most steps)
    assert sim.path_steps["dense"] + thinned.steps + sparse.steps == start - 1 + 2000
    explicit = epmflow.Simulation(cfg.replace(run={"thinned_max_plastic": 10**6}))
    explicit.advance(100)
    assert explicit.path_steps["thinned"] == 100


def test_idle_convection_compiles_to_nothing():
    """A run without convection hands the thinned kernel an IdleConvection: the convection
    kernels return at once and are not compiled for it."""
    import numpy as np

    from epmflow.drive import Drive
    from epmflow.hooks import convection as cv

    idle = cv.Convection.idle()
    assert isinstance(idle, cv.IdleConvection) and idle.tmp_u8 is None
    values, cursor = np.zeros(4), np.zeros(1, dtype=np.int64)
    assert cv.convect_lines(idle, Drive.rest(), np.zeros(1), 0.01, 1, values, cursor) is False

    @numba.njit
    def step(conv, drive, rowsum, values, cursor, lat, work):
        pending = cv.convect_lines(conv, drive, rowsum, 0.01, 1, values, cursor)
        shifted = cv.shift_rows(lat, work, conv.line_disp, conv.row_shift, conv.offset[0],
                                True, conv.shift_counts, conv.tmp, conv.tmp_u8)
        return pending, shifted

    from epmflow.dynamics import Lattice, Work

    z = np.zeros(4)
    lat = Lattice(z, z, np.zeros(4, np.uint8), np.zeros(4, np.uint8), z)
    work = Work(z, z, np.zeros(2, np.int64), np.zeros(2), np.zeros(2), np.zeros(2),
                np.zeros(2))
    assert step(idle, Drive.rest(), np.zeros(2), values, cursor, lat, work) == (False, 0)
    assert cursor[0] == 0  # no offset drawn
    assert not any("IdleConvection" in str(sig) for sig in cv._convect_lines.signatures)
