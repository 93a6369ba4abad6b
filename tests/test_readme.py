"""The README's quick start and command-line examples run as written."""

import re
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

README = Path(__file__).resolve().parents[1] / "README.md"


def blocks(lang):
    return re.findall(rf"```{lang}\n(.*?)```", README.read_text(), flags=re.S)


def test_setup_commands_are_the_ci_script():
    setup = blocks("bash")[0].strip().splitlines()
    ci = (README.parent / ".ci" / "run").read_text()
    assert len(setup) == 2
    for line in setup:
        assert line in ci


def test_docs_build_line_is_in_ci():
    """The README's docs line starts with the build tool through the venv, and CI runs it."""
    docs = [b for b in blocks("bash") if "sphinx-build" in b]
    assert len(docs) == 1
    line = docs[0].strip().split("#")[0].strip()
    assert line.startswith(".venv/bin/sphinx-build -W ")
    assert line in (README.parent / ".ci" / "run").read_text()
    assert (README.parent / "docs" / "conf.py").exists()


def test_quickstart_five_lines(tmp_path, monkeypatch):
    code = blocks("python")[0]
    assert len(code.strip().splitlines()) == 5
    monkeypatch.chdir(tmp_path)
    ns = {}
    exec(compile(code.replace("run={\"t_end\": 200}", "run={\"t_end\": 200, \"progress\": "
                              "False}"), "README", "exec"), ns)
    ds = ns["ds"]
    tail = float(ds.mean_stress_xy.sel(time=slice(100, None)).mean())
    assert 0.2 < tail < 0.3  # steady flow stress at rate 0.01 (docs/flowcurve.md: 0.253)


def test_cli_examples(tmp_path, monkeypatch):
    """Every line of the README's command-line block, in order, each in a small size. The
    first (``epmflow config > shear.toml``) runs as a process of its own (the entry point and
    its stdout); the others run in this process through the typer app (a process each cost
    most of this test's time in imports and loading the compiled kernels)."""
    from typer.testing import CliRunner

    from epmflow.cli import app

    runner = CliRunner()
    monkeypatch.chdir(tmp_path)
    lines = [ln.split("#")[0].strip() for ln in blocks("bash")[1].strip().splitlines()]
    small = {"run": ["--set", "lattice.lx=16", "--set", "lattice.ly=16", "--set",
                     "run.t_end=50", "--no-progress"],
             "resume": ["--no-progress"],
             "flowcurve": ["--set", "lattice.lx=12", "--set", "lattice.ly=12", "--set",
                           "flowcurve.strain_total=1.5", "--set",
                           "flowcurve.strain_transient=0.5", "--set",
                           "flowcurve.min_duration=10", "--no-progress"],
             "channel": ["--set", "lattice.lx=24", "--set", "run.t_end=30", "--set",
                         "channel.transient=10", "--no-progress"],
             "response": ["--lx", "24"],
             "animate": ["--max-frames", "3", "--no-progress"]}
    import shutil

    small["calibrate"] = ["--no-progress"]
    for line in lines:
        words = line.split(">")[0].split()
        if words[0] == "cp":  # the shipped example files (examples/sweep.toml, emulsion.csv)
            assert words[-1] == "."
            for name in words[1:-1]:
                shutil.copy(README.parent / name, tmp_path)
            continue
        assert words[0] == "epmflow"
        cmd = words[1]
        args = words[2:]
        if cmd == "run":  # keep the example's options, on a small lattice
            args = [a.replace("lattice.lx=64", "lattice.lx=16") for a in args]
        if cmd == "resume":
            args = ["shear.ckpt.nc", "--t-end", "80"]
        if cmd == "calibrate" and "full" in args:  # a small design
            args = [*args, "--points", "12", "--rounds", "1", "--lattice", "8"]
        elif cmd == "calibrate":  # the paper's flow curve on a small lattice
            args = [*args, "--lattice", "8"]
        if args[:1] == ["run"] and cmd == "sweep":
            args = [*args, "--no-progress"]
        full = [cmd, *args, *small.get(cmd, [])]
        if cmd == "config":
            res = subprocess.run([sys.executable, "-m", "epmflow.cli", *full], cwd=tmp_path,
                                 capture_output=True, text=True, timeout=120)
            assert res.returncode == 0, (line, res.stderr)
            (tmp_path / "shear.toml").write_text(res.stdout)
        else:
            res = runner.invoke(app, full)
            assert res.exit_code == 0, (line, res.output, res.exception)
    assert not any(tmp_path.glob("channel.ckpt*"))  # a finished run keeps no checkpoint
    for name in ("shear.toml", "shear.nc", "shear.ckpt.nc", "flowcurve.nc", "flowcurve.png",
                 "shear.gif", "channel.nc", "event.nc", "fluidity.nc", "fluidity.png",
                 "sweep/status.json", "all.nc", "all-mean.nc", "cal.nc", "calf.nc"):
        assert (tmp_path / name).exists(), name
