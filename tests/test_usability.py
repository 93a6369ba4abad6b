"""What a new user meets first (issue 23): --version and CITATION.cff, help texts, run
summaries per protocol, nested --set, the commented configuration, a finished run's
checkpoint, the calibration's edge point, the documented sweep script."""

import re
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import epmflow
from epmflow.cli import app
from epmflow.config import PROTOCOLS, Config, ConfigError, default_config, load_config

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
TINY = ["--set", "lattice.lx=8", "--set", "lattice.ly=8", "--no-progress"]


# -- 5. version and citation --------------------------------------------------------------

def test_version_option_prints_the_package_version():
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output == f"epmflow {epmflow.__version__}\n"
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert pyproject["project"]["version"] == epmflow.__version__


def test_citation_cff_names_the_package_and_the_paper():
    text = (ROOT / "CITATION.cff").read_text()
    assert text.startswith("cff-version: 1.2.0")
    assert re.search(rf'^version: "{re.escape(epmflow.__version__)}"$', text, re.M)
    assert "type: software" in text and "preferred-citation:" in text
    assert "A mesoscopic model for the rheology of soft amorphous solids" in text
    assert "family-names: Nicolas" in text and "family-names: Barrat" in text


# -- 3. help texts --------------------------------------------------------------------------

def _help(*words):
    res = runner.invoke(app, [*words, "--help"], terminal_width=100)
    assert res.exit_code == 0, res.output
    return res.output


COMMANDS = [["run"], ["channel"], ["resume"], ["flowcurve"], ["plot"], ["response"],
            ["analyze"], ["calibrate"], ["paper"], ["animate"], ["config"], ["sweep", "run"],
            ["sweep", "status"], ["sweep", "collect"]]


@pytest.mark.parametrize("words", COMMANDS, ids=["-".join(w) for w in COMMANDS])
def test_help_shows_no_bool_metavar_and_keeps_brackets(words):
    text = _help(*words)
    assert "<bool>" not in text
    if words[0] in ("paper", "animate", "sweep") and "--progress" in text:  # (on by default)
        assert "default: run.progress" not in " ".join(text.split())
    if words[0] == "sweep":  # (rich markup ate "[base], [axes], [sweep]")
        assert "Sweep TOML file: [base], [axes], [sweep]." in " ".join(text.split())


def test_channel_help_names_the_channel_job_and_set_shows_nested_tables():
    text = " ".join(_help("channel").split())
    assert "embedded channel job" in text and "simple shear" not in text
    assert "material.rows.sigma_y=[" in " ".join(_help("run").split())


def test_stop_reasons_read_as_words():
    from epmflow.cli import _stop_words

    assert _stop_words({"stop_reason": "interrupted", "stop_signal": "SIGTERM"}) == \
        "interrupted by SIGTERM"
    assert _stop_words({"stop_reason": "t_end"}) == "reached run.t_end"
    assert _stop_words({"stop_reason": "wall_time"}) == "stopped by run.wall_time"


# -- 3. run summaries per protocol ---------------------------------------------------------

SUMMARIES = {
    "oscillatory": (["loading.angular_frequency=1.0", "loading.strain_amplitude=0.3",
                     "run.t_end=40"], r"G' = [0-9.]+( \+- [0-9.e-]+)?, G'' = [0-9.]+"),
    "startup": (["loading.shear_rate=0.1", "run.t_end=30"],
                r"stress overshoot: peak [0-9.]+ at strain .*overshoot peak/steady - 1 = "),
    "relaxation": (["loading.shear_rate=0.1", "relaxation.preshear_strain=0.5",
                    "run.t_end=30"], r"after cessation: stress [0-9.]+ -> residual [0-9.]+"),
    "shear_stress": (["loading.shear_stress=0.9", "run.t_end=30"],
                     r"creep at stress 0.9: (flows|arrested).*final shear rate"),
}


@pytest.mark.parametrize("protocol", SUMMARIES)
def test_run_summary_prints_what_the_protocol_measures(protocol, tmp_path):
    sets, pattern = SUMMARIES[protocol]
    args = ["run", "-o", str(tmp_path / "r.nc"), *TINY, "--set",
            f'loading.protocol="{protocol}"']
    for s in sets:
        args += ["--set", s]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert re.search(pattern, res.output), res.output
    assert "<sigma_xy>" not in res.output  # (the simple-shear line means nothing here)
    assert "+- nan" not in res.output  # (a short run's error is left out, not printed NaN)


# -- 3. a finished run's checkpoint, git status ----------------------------------------------

def test_a_finished_run_removes_its_default_checkpoint_unless_asked(tmp_path):
    small = [*TINY, "--set", "run.t_end=20"]
    res = runner.invoke(app, ["run", "-o", str(tmp_path / "a.nc"), *small])
    assert res.exit_code == 0, res.output
    assert "no checkpoint kept" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.nc"]
    res = runner.invoke(app, ["run", "-o", str(tmp_path / "b.nc"), "--keep-checkpoint",
                              *small])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "b.ckpt.nc").exists() and (tmp_path / "b.ckpt.data").is_dir()
    res = runner.invoke(app, ["run", "-o", str(tmp_path / "c.nc"), "--checkpoint",
                              str(tmp_path / "c-state.nc"), *small])
    assert res.exit_code == 0 and (tmp_path / "c-state.nc").exists()  # named: kept
    res = runner.invoke(app, ["resume", str(tmp_path / "b.ckpt.nc"), "--t-end", "30",
                              "--no-progress"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "b.ckpt.nc").exists()  # (an input: never removed)


def test_the_readme_first_commands_outputs_are_ignored_by_git():
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    for name in ("epmflow.nc", "epmflow.ckpt.nc", "epmflow.ckpt.data/seg-0.nc"):
        res = subprocess.run(["git", "check-ignore", "-q", name], cwd=ROOT)
        assert res.returncode == 0, name


# -- 3. calibrate's progress default ---------------------------------------------------------

@pytest.mark.parametrize("flag, expected", [([], True), (["--no-progress"], False),
                                            (["--progress"], True)])
def test_calibrate_progress_defaults_to_run_progress(tmp_path, monkeypatch, flag, expected):
    import epmflow.analysis.flowcurve as fc

    seen = []

    def fake(config, rates, seeds, progress=False, **kw):
        seen.append(progress)
        raise ValueError("stop here")

    monkeypatch.setattr(fc, "run_flow_curve", fake)
    csv = tmp_path / "d.csv"
    csv.write_text("shear_rate_1/s,stress_Pa\n0.1,10\n1,12\n10,20\n")
    res = runner.invoke(app, ["calibrate", str(csv), "-o", str(tmp_path / "c.nc"), *flag])
    assert res.exit_code == 2 and "stop here" in res.output
    assert seen == [expected]  # (was bool(None) = False without a flag)


# -- 3. nested --set ----------------------------------------------------------------------------

def test_set_reaches_nested_tables_by_dotted_path():
    cfg = load_config(None, ["lattice.ly=4", "material.rows.sigma_y=[1.2, 1, 1, 1.2]",
                             "material.rows.tau=[1, 2, 2, 1]"])
    assert cfg.material.rows == {"sigma_y": [1.2, 1.0, 1.0, 1.2], "tau": [1.0, 2.0, 2.0, 1.0]}
    res = runner.invoke(app, ["config", "--bare", "--set", "lattice.ly=2", "--set",
                              "material.rows.x_loc=[0.2,0.3]"])
    assert res.exit_code == 0, res.output
    assert tomllib.loads(res.output)["material"]["rows"] == {"x_loc": [0.2, 0.3]}
    with pytest.raises(ConfigError, match=r"lattice\.lx is not a table"):
        load_config(None, ["lattice.lx.a=1"])
    with pytest.raises(ConfigError, match="not a per-row field"):
        load_config(None, ["material.rows.mu=[1]"])
    res = runner.invoke(app, ["run", "--set", "material.rows.nope=[1]", *TINY])
    assert res.exit_code == 2 and res.output.count("\n") == 1


# -- 3. the calibration's edge point -----------------------------------------------------------

def test_a_fit_at_the_windows_edge_gives_every_used_point_a_residual():
    """The best time scale lies beyond the simulated window: the fit stops at its edge,
    where the last measured point must still have a model value (it was NaN, yet counted)."""
    from epmflow.analysis import calibration as cal

    rates = np.geomspace(1e-4, 1.0, 9)
    stress = 0.3 + 0.6 * rates**0.5
    for top in (3.0, 10.0, 30.0):
        r = np.geomspace(top / 10, top, 10)
        measured = cal.MeasuredFlowCurve(r, 50 * (0.3 + 0.6 * r**0.5))
        sc = cal.fit_scales((rates, stress, 0.01 * stress), measured, scatter=0.02)
        assert r.max() * sc.time_scale <= rates.max() * (1 + 1e-12)
        ds = cal.calibration_dataset(measured, sc, rates, stress)
        used = ds.used_in_fit.values == 1
        assert used.sum() == sc.n_points == 10
        assert np.isfinite(ds.relative_residual.values[used]).all()


# -- 4. the commented configuration ----------------------------------------------------------

def test_every_field_has_units_and_the_commented_config_reads_back():
    from epmflow.config import FIELD_UNITS

    names = {f"{t}.{f}" for t, info in Config.model_fields.items()
             for f in info.annotation.model_fields}
    assert names == set(FIELD_UNITS)  # (a new field needs its units)
    res = runner.invoke(app, ["config"])
    assert res.exit_code == 0
    text = res.output
    assert load_config_text(text) == default_config()
    for name in ("lx", "sigma_uy", "shear_rate", "dt", "harmonics", "wall_kernel"):
        assert re.search(rf"^# {name}: .+\n(# .*\n)*#   units: .+; allowed: .+; default: ",
                         text, re.M), name
    assert '"channel", "couette"' in text  # allowed values of a Literal
    assert "# (unset: write `max_steps = VALUE` here to set it)" in text
    res = runner.invoke(app, ["config", "--set", "lattice.lx=8", "--set",
                              "run.max_steps=5"])
    cfg = load_config_text(res.output)
    assert cfg.lattice.lx == 8 and cfg.run.max_steps == 5


def load_config_text(text):
    return Config.model_validate(tomllib.loads(text))


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_config_protocol_writes_the_tables_it_uses(protocol, tmp_path):
    res = runner.invoke(app, ["config", "--protocol", protocol])
    assert res.exit_code == 0, res.output
    data = tomllib.loads(res.output)
    own = {"channel": "channel", "couette": "channel",
           "couette_cell": "channel"}.get(protocol, protocol)
    expected = {"lattice", "material", "loading", "run", "convection"}
    expected |= {own, protocol} & set(Config.model_fields)  # (the cell: channel, couette_cell)
    assert set(data) == expected
    assert data["loading"]["protocol"] == protocol
    path = tmp_path / "p.toml"
    path.write_text(res.output)
    cfg = load_config(path)  # (the protocol check passes: only its own fields)
    base = default_config("channel" if own == "channel" else "default")
    # (the cell's template: torque control)
    extra = {"couette_cell": {"drive": "wall_stress"}} if protocol == "couette_cell" else {}
    assert cfg == base.replace(loading={"protocol": protocol}, **extra)
    res = runner.invoke(app, ["config", "--protocol", "spin"])
    assert res.exit_code == 2 and "--protocol: must be one of" in res.output


def test_commented_config_keeps_non_default_fields_of_other_tables():
    from epmflow.config import commented_toml

    cfg = default_config().replace(loading={"protocol": "oscillatory"},
                                   flowcurve={"seeds": 3})
    assert load_config_text(commented_toml(cfg, "oscillatory")) == cfg


# -- 3. the documented sweep script ------------------------------------------------------------

def test_docs_sweep_python_example_is_a_guarded_script():
    """Dask's worker processes import the main module: a script without the guard starts
    the cluster again in each worker ("Nanny failed to start"). The page says so."""
    page = (ROOT / "docs" / "sweeps.md").read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", page, re.S) if "run_sweep(" in b
              and "SLURMCluster" not in b]
    assert blocks
    for code in blocks:
        assert 'if __name__ == "__main__":' in code
        compile(code, "sweeps.md", "exec")
        guard = code.index('if __name__ == "__main__":')
        assert code.index("run_sweep(sweep") > guard
    assert "Nanny failed to start" in " ".join(page.split())
    assert 'base = "channel.toml"' not in page or "epmflow config --protocol channel" in page
