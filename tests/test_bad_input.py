"""Bad input, as a table: every case exits with status 2 (or its documented status) before
any compute, prints exactly one line ``error: <field>: <what is wrong>`` and no traceback, and
leaves no output file behind.

:data:`CASES` holds the hand-written cases (issue 14, items 6, 9 and 10: a TOML file that is
not UTF-8, centre walls with an odd refine, the GPU backend without CuPy, ``epmflow plot``
into an unknown format, options a run's protocol would ignore, whole tables of the wrong
type, sweep files) and a generated sweep over the configuration: every numeric field of
every table with a value below its bound, NaN, infinities, a string (and a fraction for
integers), every table with an unknown key and as a non-table, malformed ``--set``. They run
in-process through typer's CliRunner (milliseconds each); a few run as real processes, and
Ctrl-C during start-up is sent to one (exit 130). ``test_the_table_is_broad`` asserts how
many cases there are (354 when written; at least 300).
"""

import os
import signal
import subprocess
import sys
import time
import typing

import pytest
from annotated_types import Ge, Gt, Le, Lt
from pydantic import BaseModel
from typer.testing import CliRunner

import epmflow
from epmflow.cli import app
from epmflow.config import Config

runner = CliRunner()
SMALL = ["--set", "lattice.lx=16", "--set", "lattice.ly=16", "--set", "run.t_end=1",
         "--set", "run.record_interval=0.5", "--no-progress"]
EPMFLOW = [sys.executable, "-m", "epmflow.cli"]
CELL = ["run", *SMALL, "--set", "loading.protocol=couette_cell"]
NOT_UTF8 = b"[lattice]\nlx = 16  # caf\xe9\n"
PLOTTABLE = {"r.nc": b"not read: the format is checked first"}


def _cuda_available() -> bool:
    try:
        import cupy

        return cupy.cuda.runtime.getDeviceCount() > 0
    except Exception:
        return False


def case(cid, args, substring, files=None, code=2):
    return pytest.param(args, files or {}, code, substring, id=cid)


# -- hand-written cases: (id, command line, expected part of the error line, input files) --
CASES = [
    # item 6: tracebacks before
    case("toml-not-utf8", ["run", "c.toml", *SMALL], "c.toml: not UTF-8 text",
         {"c.toml": NOT_UTF8}),
    case("sweep-not-utf8", ["sweep", "status", "s.toml"], "s.toml: not valid TOML",
         {"s.toml": NOT_UTF8}),
    case("toml-syntax", ["run", "c.toml", *SMALL], "c.toml: not valid TOML",
         {"c.toml": "[lattice\n"}),
    case("toml-missing", ["run", "nope.toml", *SMALL], "nope.toml: cannot read"),
    case("centre-walls-refine-1", ["channel", *SMALL, "--set", 'channel.walls="centre"',
                                   "--set", "lattice.refine=1"], "lattice.refine: "),
    case("centre-walls-refine-3", ["channel", *SMALL, "--set", 'channel.walls="centre"',
                                   "--set", "lattice.refine=3"], "needs an even refine"),
    case("centre-walls-in-file", ["channel", "c.toml", *SMALL], "lattice.refine: ",
         {"c.toml": '[lattice]\nrefine = 1\n[channel]\nwalls = "centre"\n'}),
    case("channel-refine-1", ["channel", *SMALL, "--set", "lattice.refine=1"],
         "lattice.refine: a channel needs refine >= 2 (got 1)"),
    case("couette-refine-1", ["run", "c.toml", *SMALL], "lattice.refine: a channel needs",
         {"c.toml": '[lattice]\nrefine = 1\n[loading]\nprotocol = "couette"\n'}),
    case("centre-walls-ly-2", ["channel", *SMALL, "--set", 'channel.walls="centre"',
                               "--set", "lattice.ly=2"], "lattice.ly: "),
    case("gpu-backend-channel", ["channel", *SMALL, "--set", "run.backend=gpu"],
         'run.backend: "gpu" supports the periodic geometry'),
    pytest.param(["run", *SMALL, "--set", "run.backend=gpu"], {}, 2,
                 'run.backend: "gpu" needs CuPy', id="gpu-backend-without-cupy",
                 marks=pytest.mark.skipif(_cuda_available(), reason="CUDA is available")),
    case("plot-unknown-format", ["plot", "r.nc", "-o", "r.foo"],
         "--output: r.foo: unknown image format .foo; supported: ", PLOTTABLE),
    case("plot-no-extension", ["plot", "r.nc", "-o", "figure"], "unknown image format (none)",
         PLOTTABLE),
    case("plot-into-a-file", ["plot", "r.nc", "-o", "r.nc/f.png"], "a parent is a file",
         PLOTTABLE),
    case("plot-missing-input", ["plot", "none.nc"], "none.nc: no such file"),
    case("resume-t-end-inf", ["resume", "r.ckpt.nc", "--t-end", "inf"], "--t-end: ",
         {"r.ckpt.nc": b"not read"}),
    # item 9: options a run would ignore
    case("shear-stress-in-shear-rate-run", ["run", *SMALL, "--set", "loading.shear_stress=0.3"],
         "loading.shear_stress: only used by protocol shear_stress (this run: shear_rate)"),
    case("shear-stress-in-file", ["run", "c.toml", *SMALL], "loading.shear_stress: only used",
         {"c.toml": "[loading]\nshear_stress = 0.3\n"}),
    case("grad-p-in-simple-shear", ["run", *SMALL, "--set", "loading.grad_p=-0.05"],
         "loading.grad_p: only used by protocol channel (this run: shear_rate)"),
    case("channel-table-in-simple-shear", ["run", "c.toml", *SMALL],
         "channel.transient: only used by protocol channel or couette",
         {"c.toml": "[channel]\ntransient = 5.0\n"}),
    case("channel-walls-in-oscillatory", ["run", *SMALL, "--set", "loading.protocol=oscillatory",
                                          "--set", 'channel.walls="centre"'],
         "channel.walls: only used by protocol channel or couette or couette_cell (this run: "
         "oscillatory)"),
    case("wall-stress-in-couette", ["channel", *SMALL, "--set", "loading.protocol=couette",
                                    "--set", "loading.wall_stress=0.3"],
         "loading.wall_stress: only used by protocol channel or couette_cell (this run: couette)"),
    case("wall-velocity-in-channel", ["channel", *SMALL, "--set", "loading.wall_velocity=0.3"],
         "loading.wall_velocity: only used by protocol couette or couette_cell (this run: "
         "channel)"),
    case("wall-stress-option-with-grad-p", ["channel", "c.toml", *SMALL, "--wall-stress", "0.48"],
         "--wall-stress: not used when loading.grad_p is set",
         {"c.toml": '[loading]\nprotocol = "channel"\ngrad_p = -0.05\n'}),
    case("wall-stress-and-grad-p-in-file", ["run", "c.toml", *SMALL],
         "loading.wall_stress: not used when loading.grad_p is set",
         {"c.toml": '[loading]\nprotocol = "channel"\ngrad_p = -0.05\nwall_stress = 0.3\n'}),
    case("channel-command-simple-shear", ["channel", *SMALL, "--set",
                                          "loading.protocol=shear_rate"],
         "loading.protocol: the channel command runs protocol channel or couette"),
    # issue 26: the Couette cell and body forces
    case("cell-without-drive", [*CELL], "couette_cell.drive: unset; give loading.wall_stress"),
    case("cell-with-both-drives", [*CELL, "--set", "loading.wall_stress=0.3",
                                   "--set", "loading.wall_velocity=0.1"],
         "loading.wall_stress: a couette_cell is driven by loading.wall_stress"),
    case("cell-inner-radius-zero", [*CELL, "--set", "loading.wall_stress=0.3",
                                    "--set", "couette_cell.inner_radius=0"],
         "couette_cell.inner_radius: "),
    case("cell-unused-drive", [*CELL, "--set", "couette_cell.drive=wall_stress",
                               "--set", "loading.wall_velocity=0.3"],
         "loading.wall_velocity: not used when couette_cell.drive = wall_stress"),
    case("cell-drive-unknown", [*CELL, "--set", "couette_cell.drive=torque"],
         "couette_cell.drive: "),
    case("cell-without-restore", [*CELL, "--set", "loading.wall_stress=0.3",
                                  "--set", "channel.restore_homogeneity=false"],
         "channel.restore_homogeneity: a couette_cell imposes its stress profile"),
    case("cell-table-in-channel", ["channel", *SMALL, "--set", "couette_cell.inner_radius=8"],
         "couette_cell.inner_radius: only used by protocol couette_cell (this run: channel)"),
    case("body-force-wrong-length", ["channel", *SMALL, "--set", "channel.body_force=[0.1]"],
         "channel.body_force: needs lattice.ly = 16 values, one per row (got 1)"),
    case("body-force-in-couette", ["channel", *SMALL, "--set", "loading.protocol=couette",
                                   "--set", "channel.body_force=[0.1]"],
         "channel.body_force: only used by protocol channel (this run: couette)"),
    case("body-force-with-wall-stress", ["channel", *SMALL, "--set", "loading.wall_stress=0.3",
                                         "--set", f"channel.body_force={[0.1] * 16}"],
         "loading.wall_stress: not used when channel.body_force is set"),
    case("body-force-nan", ["channel", *SMALL, "--set", f"channel.body_force={[0.1] * 15}"[:-1]
                            + ", nan]"], "channel.body_force.15: Input should be a finite"),
    # item 10: one line, no dump of a table or of the configuration
    case("flowcurve-rates-negative", ["run", *SMALL, "--set", "flowcurve.rates=[1e-2, -1]"],
         "flowcurve: rates must be positive finite numbers"),
    case("whole-table-as-list", ["run", "c.toml", *SMALL], "lattice: must be a table",
         {"c.toml": "lattice = [16, 16]\n"}),
    case("whole-table-as-array-of-tables", ["run", "c.toml", *SMALL], "run: must be a table",
         {"c.toml": "[[run]]\nt_end = 1\n"}),
    case("set-a-whole-table", ["run", *SMALL, "--set", "run=5"], "expected table.field=value"),
    case("sweep-base-number", ["sweep", "status", "s.toml"],
         "base: must be a configuration file's name or a [base] table", {"s.toml": "base = 3\n"}),
    case("sweep-base-list", ["sweep", "status", "s.toml"], "base: must be a configuration",
         {"s.toml": "base = [1]\n"}),
    case("sweep-axes-number", ["sweep", "status", "s.toml"], "axes: must be a table",
         {"s.toml": "axes = 3\n"}),
    case("sweep-table-number", ["sweep", "status", "s.toml"], "sweep: must be a table",
         {"s.toml": "sweep = 5\n"}),
    case("sweep-base-lattice-number", ["sweep", "status", "s.toml"],
         "base.lattice: must be a table", {"s.toml": "[base]\nlattice = 3\n"}),
    case("sweep-axis-not-a-list", ["sweep", "status", "s.toml"], "axes.lattice.lx: ",
         {"s.toml": '[axes]\n"lattice.lx" = 3\n'}),
    case("sweep-axis-nested-values", ["sweep", "status", "s.toml"],
         "values must be numbers, strings or booleans",
         {"s.toml": '[axes]\n"lattice.lx" = [[1]]\n'}),
    case("sweep-axis-unknown-field", ["sweep", "status", "s.toml"], "unknown field",
         {"s.toml": '[axes]\n"lattice.nope" = [1]\n'}),
    case("sweep-point-invalid", ["sweep", "status", "s.toml"], "point lattice.lx = 1: lattice.lx",
         {"s.toml": '[axes]\n"lattice.lx" = [1]\n'}),
    case("sweep-unknown-key", ["sweep", "status", "s.toml"], "nope: unknown key",
         {"s.toml": "nope = 1\n"}),
    case("sweep-seeds-string", ["sweep", "status", "s.toml"], "sweep.seeds: ",
         {"s.toml": '[sweep]\nseeds = "a"\n'}),
    case("flowcurve-rates-option", ["flowcurve", *SMALL, "--rates", "1e-2,abc"], "--rates: "),
    case("flowcurve-rates-option-negative", ["flowcurve", *SMALL, "--rates", "-1"], "--rates: "),
    case("unknown-table-in-file", ["run", "c.toml", *SMALL], "nope: unknown key; allowed: ",
         {"c.toml": "[nope]\nx = 1\n"}),
    case("cross-field-dt", ["run", *SMALL, "--set", "run.dt=0.5"], "run.dt must be <= 0.1 tau"),
    case("response-geometry", ["response", "--geometry", "torus"], "--geometry: must be one of"),
]

# issue 22: the probe's cases (a careful cluster user), each one line and exit 2, no file
# written or replaced (tests/test_data_safety.py holds those that need real runs)
SPEC = ('[base]\nlattice = {lx = 16, ly = 16}\nrun = {t_end = 1.0, record_interval = 0.5}\n'
        '[axes]\n"loading.shear_rate" = [0.1]\n')
ONE_RATE = "shear_rate_1/s,stress_Pa\n" + "".join(f"1.0,{10 + i}\n" for i in range(6))
SHORT_SPAN = "shear_rate_1/s,stress_Pa\n1.0,10\n1.5,11\n2.0,12\n2.5,13\n"
SWEEP_RUNS = {"s.toml": SPEC + '[sweep]\noutput = "runs"\n',
              "runs/status.json": '{"sweep": "1 run", "runs": {}}',
              "runs/r.nc": b"a run of the sweep"}
CASES += [
    case("probe-strain-amplitude-in-shear-rate", ["run", *SMALL, "--set",
                                                  "loading.strain_amplitude=0.1"],
         "loading.strain_amplitude: only used by protocol oscillatory (this run: shear_rate)"),
    case("probe-angular-frequency-in-shear-rate", ["run", *SMALL, "--set",
                                                   "loading.angular_frequency=0.2"],
         "loading.angular_frequency: only used by protocol oscillatory"),
    case("probe-waiting-time-in-shear-rate", ["run", *SMALL, "--set", "startup.waiting_time=5"],
         "startup.waiting_time: only used by protocol startup (this run: shear_rate)"),
    case("probe-preshear-in-shear-rate", ["run", *SMALL, "--set",
                                          "relaxation.preshear_strain=2"],
         "relaxation.preshear_strain: only used by protocol relaxation (this run: shear_rate)"),
    case("probe-oscillatory-table-in-shear-rate", ["run", "c.toml", *SMALL],
         "oscillatory.samples_per_cycle: only used by protocol oscillatory",
         {"c.toml": "[oscillatory]\nsamples_per_cycle = 32\n"}),
    case("probe-sweep-axis-unused", ["sweep", "status", "s.toml"],
         "axes: point loading.strain_amplitude = 0.1: loading.strain_amplitude: only used by "
         "protocol oscillatory", {"s.toml": SPEC.replace("shear_rate", "strain_amplitude")}),
    case("probe-sweep-base-table-unused", ["sweep", "status", "s.toml"],
         "base.startup.waiting_time: only used by protocol startup",
         {"s.toml": SPEC + "[base.startup]\nwaiting_time = 3.0\n"}),
    case("probe-flowcurve-channel", ["flowcurve", *SMALL, "--set", 'loading.protocol="channel"'],
         "loading.protocol: the flowcurve command runs protocol shear_rate"),
    case("probe-flowcurve-shear-stress", ["flowcurve", *SMALL, "--set",
                                          'loading.protocol="shear_stress"'],
         "loading.protocol: the flowcurve command runs protocol shear_rate"),
    case("probe-refine-bool", ["run", *SMALL, "--set", "lattice.refine=true"],
         "lattice.refine: Input should be a valid integer (got True)"),
    case("probe-snapshots-string", ["run", *SMALL, "--set", 'run.snapshots="yes"'],
         "run.snapshots: Input should be a valid boolean (got 'yes')"),
    case("probe-calibrate-one-rate", ["calibrate", "d.csv"], "1 distinct shear rate(s)",
         {"d.csv": ONE_RATE}),
    case("probe-calibrate-short-span", ["calibrate", "d.csv"], "spans 0.40 decades",
         {"d.csv": SHORT_SPAN}),
    case("probe-calibrate-full-short-span", ["calibrate", "d.csv", "--fit", "full"],
         "fitting 5 parameters needs at least 6", {"d.csv": SHORT_SPAN}),
    case("probe-sites-not-netcdf", ["run", *SMALL, "--set", 'material.sites="s.nc"'],
         "material.sites: s.nc: not a readable netCDF file", {"s.nc": b"junk"}),
    case("probe-initial-state-not-a-checkpoint", ["run", *SMALL, "--set",
                                                  'loading.protocol="startup"', "--set",
                                                  'startup.initial_state="i.nc"'],
         "startup.initial_state: i.nc is not a readable epmflow checkpoint", {"i.nc": b"junk"}),
    case("probe-response-huge", ["response", "--lx", "100000", "--ly", "100000"],
         "--lx: at most 4096 blocks (got 100000)"),
    case("probe-response-output-folder", ["response", "--lx", "8", "--ly", "8", "-o", ""],
         "output .: is a directory"),
    case("probe-run-output-empty", ["run", *SMALL, "-o", ""], "output .: is a directory"),
    case("probe-paper-output-a-file", ["paper", "--smoke", "-o", "p.txt"],
         "--output p.txt: is a file; paper writes a folder", {"p.txt": "x"}),
    case("probe-scheduler-malformed", ["sweep", "run", "s.toml", "--scheduler", "garbage"],
         "--scheduler garbage: cannot connect (ValueError: missing port number",
         {"s.toml": SPEC}),
    case("probe-paper-scheduler-malformed", ["paper", "--smoke", "-o", "p", "--scheduler",
                                             "nope://x:1"],
         "--scheduler nope://x:1: cannot connect (ValueError: unknown address scheme"),
    case("probe-resume-onto-its-checkpoint", ["resume", "x.ckpt.nc", "-o", "x.ckpt.nc"],
         "output x.ckpt.nc: is an input of this command", {"x.ckpt.nc": b"not read"}),
    case("probe-run-onto-its-config", ["run", "c.toml", *SMALL, "-o", "c.toml", "--overwrite"],
         "output c.toml: is an input of this command", {"c.toml": "[run]\nseed = 1\n"}),
    case("probe-run-checkpoint-onto-its-config", ["run", "c.toml", *SMALL, "--checkpoint",
                                                  "c.toml"],
         "checkpoint c.toml: is an input of this command", {"c.toml": "[run]\nseed = 1\n"}),
    case("probe-run-onto-its-sites", ["run", *SMALL, "--set", 'material.sites="s.nc"', "-o",
                                      "s.nc", "--overwrite"],
         "output s.nc: is an input of this command", {"s.nc": b"sites"}),
    case("probe-flowcurve-onto-a-run", ["flowcurve", *SMALL, "-o", "r.nc"],
         "output r.nc: exists; use --overwrite or another -o", {"r.nc": b"a finished run"}),
    case("probe-response-onto-a-file", ["response", "--lx", "8", "--ly", "8", "-o", "r.nc"],
         "output r.nc: exists; use --overwrite", {"r.nc": b"a result"}),
    case("probe-analyze-onto-its-channel", ["analyze", "bulk", "ch.nc", "--flowcurve", "fc.nc",
                                            "-o", "ch.nc", "--overwrite"],
         "output ch.nc: is an input of this command",
         {"ch.nc": b"channel run", "fc.nc": b"flow curve"}),
    case("probe-analyze-existing", ["analyze", "bulk", "ch.nc", "--flowcurve", "fc.nc", "-o",
                                    "a.nc"], "output a.nc: exists",
         {"ch.nc": b"channel run", "fc.nc": b"flow curve", "a.nc": b"old"}),
    case("probe-calibrate-onto-its-flowcurve", ["calibrate", "d.csv", "--flowcurve", "fc.nc",
                                                "-o", "fc.nc", "--overwrite"],
         "output fc.nc: is an input of this command", {"d.csv": ONE_RATE, "fc.nc": b"fc"}),
    case("probe-collect-onto-a-run-of-the-sweep", ["sweep", "collect", "s.toml", "-o",
                                                   "runs/r.nc", "--overwrite"],
         "output runs/r.nc: is in the sweep folder", SWEEP_RUNS),
    case("probe-collect-into-the-sweep-folder", ["sweep", "collect", "s.toml", "-o",
                                                 "runs/all.nc", "--overwrite"],
         "is in the sweep folder", SWEEP_RUNS),
    case("probe-collect-onto-its-spec", ["sweep", "collect", "s.toml", "-o", "s.toml",
                                         "--overwrite"],
         "output s.toml: is an input of this command", {"s.toml": SPEC}),
    case("probe-collect-existing", ["sweep", "collect", "s.toml", "-o", "all.nc"],
         "output all.nc: exists", {"s.toml": SPEC, "all.nc": b"old"}),
    case("probe-run-into-a-sweep-folder", ["run", *SMALL, "-o", "runs/x.nc"],
         "is in the sweep folder", SWEEP_RUNS),
    case("probe-plot-existing", ["plot", "r.nc", "-o", "r.png"], "output r.png: exists",
         {**PLOTTABLE, "r.png": b"old"}),
    case("probe-animate-existing", ["animate", "r.nc", "-o", "r.gif"], "output r.gif: exists",
         {"r.nc": b"run", "r.gif": b"old"}),
]

MALFORMED_SET = ["lattice.lx", "=1", "lattice=1", "lattice.lx.y=1", ".lx=1", "lattice.=1",
                 "nope.lx=1", "run"]
CASES += [case(f"set-malformed-{i}", ["run", *SMALL, "--set", s], "--set ")
          for i, s in enumerate(MALFORMED_SET)]


# -- generated: every field of every table --------------------------------------------------
def _tables() -> dict[str, type[BaseModel]]:
    return {name: info.annotation for name, info in Config.model_fields.items()}


def _bad_values(info) -> list[str]:
    """TOML texts of values the field must refuse."""
    ann = info.annotation
    args = [a for a in typing.get_args(ann) if a is not type(None)] or [ann]
    kind = args[0]
    bounds = {type(m): getattr(m, next(iter(m.__dataclass_fields__)))
              for m in info.metadata if isinstance(m, Gt | Ge | Lt | Le)}
    if typing.get_origin(kind) is typing.Literal:
        return ['"nope"', "3"]
    if kind is bool:
        return ['"maybe"', "2"]
    if typing.get_origin(kind) is list:
        return ["[]", '["a"]', "3"] if info.metadata else ['["a"]', "3"]
    if kind not in (int, float):
        return []
    out = ['"abc"', "nan", "inf", "-inf"]
    if kind is int:
        out.append("1.5")
    if Gt in bounds:
        out.append(repr(bounds[Gt]))
        out.append(repr(bounds[Gt] - 1))
    if Ge in bounds:
        out.append(repr(bounds[Ge] - 1))
    if Lt in bounds:
        out.append(repr(bounds[Lt]))
    if Le in bounds:
        out.append(repr(bounds[Le] + 1))
    return out


FIELD_CASES = []
for _table, _model in _tables().items():
    for _name, _info in _model.model_fields.items():
        for _value in _bad_values(_info):
            FIELD_CASES.append(case(f"{_table}.{_name}={_value}",
                                    ["run", *SMALL, "--set", f"{_table}.{_name}={_value}"],
                                    f"{_table}."))
    FIELD_CASES.append(case(f"{_table}.unknown-key", ["run", *SMALL, "--set",
                                                      f"{_table}.nope=1"],
                            f"{_table}.nope: unknown key; allowed: "))
    FIELD_CASES.append(case(f"{_table}-not-a-table", ["run", "c.toml", *SMALL],
                            f"{_table}: must be a table", {"c.toml": f"{_table} = 3\n"}))
FIELD_CASES.append(case("startup.initial_state-missing",
                        ["run", *SMALL, "--set", "startup.initial_state=none.ckpt.nc"],
                        "startup.initial_state: no such file"))
ALL_CASES = CASES + FIELD_CASES


def _one_error_line(res_output: str) -> str:
    assert "Traceback" not in res_output, res_output
    lines = [ln for ln in res_output.splitlines() if ln.strip()]
    assert len(lines) == 1, res_output
    assert lines[0].startswith("error: "), res_output
    return lines[0]


@pytest.mark.parametrize(("args", "files", "code", "substring"), ALL_CASES)
def test_bad_input(tmp_path, monkeypatch, args, files, code, substring):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("EPMFLOW_GPU_XP", raising=False)
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(text if isinstance(text, bytes) else text.encode())
    res = runner.invoke(app, args)
    assert res.exit_code == code, res.output
    line = _one_error_line(res.output)
    assert substring in line, line
    on_disk = {p.relative_to(tmp_path).as_posix(): p.read_bytes()
               for p in tmp_path.rglob("*") if p.is_file()}
    assert on_disk == {k: v if isinstance(v, bytes) else v.encode()  # nothing written or
                       for k, v in files.items()}                    # replaced


def test_the_table_is_broad():
    # at the time of writing: 53 hand-written cases and 301 generated from the configuration's
    # fields (354); a new field adds its own cases
    assert len(ALL_CASES) >= 300, len(ALL_CASES)


@pytest.mark.parametrize(("args", "files", "substring"), [
    (["run", "c.toml", "-o", "r.nc"], {"c.toml": NOT_UTF8}, "c.toml: not UTF-8 text"),
    (["channel", "--set", "loading.protocol=shear_rate", "-o", "r.nc"], {},
     "loading.protocol: the channel command runs protocol channel or couette"),
    (["plot", "r.nc", "-o", "r.foo"], PLOTTABLE, "unknown image format .foo"),
], ids=["not-utf8", "channel-protocol", "plot-format"])
def test_bad_input_in_a_real_process(tmp_path, args, files, substring):
    for name, text in files.items():
        (tmp_path / name).write_bytes(text)
    res = subprocess.run(EPMFLOW + args, cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2, res.stderr
    assert substring in _one_error_line(res.stdout + res.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(files)


def _sigint_default():
    """A terminal's process: SIGINT at its default (a test suite started in the background,
    with `&` or nohup, passes SIGINT on ignored, and the interpreter then never raises
    KeyboardInterrupt during the start-up)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_during_start_up_prints_one_line_and_exits_130(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(epmflow.__path__[0].rsplit(os.sep, 1)[0]), os.environ.get("PYTHONPATH", "")]))
    code = "from epmflow.cli import main; main()"  # what the console script does
    hits = 0
    for delay in (0.1, 0.3, 0.6):  # (imports alone take longer)
        proc = subprocess.Popen([sys.executable, "-c", code, "run", "-o", "r.nc",
                                 "--no-progress"], cwd=tmp_path, env=env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                preexec_fn=_sigint_default)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        if proc.returncode == -signal.SIGINT and "epmflow/cli.py" not in err:
            # (on a loaded machine the signal can land while the interpreter itself starts,
            # before any line of epmflow.cli runs: nothing there to handle it)
            continue
        hits += 1
        assert proc.returncode == 130, err
        assert "Traceback" not in err, err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("interrupted (SIGINT)"), err
        assert not any(tmp_path.iterdir())
    assert hits >= 1


_INTERRUPT_AN_IMPORT = """
import os, signal, sys
class Interrupt:  # Ctrl-C at the moment {name} starts to import
    def find_spec(self, name, path=None, target=None):
        if name == {name!r}:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signal.SIGINT)
sys.meta_path.insert(0, Interrupt())
from epmflow.cli import main; main()
"""


@pytest.mark.parametrize("module", ["numba._devicearray", "numba", "numpy"])
def test_ctrl_c_while_a_compiled_extension_imports_prints_one_line(tmp_path, module):
    # numba._devicearray: the one CI caught; numba's _dispatcher, interrupted there, printed
    # the KeyboardInterrupt's traceback itself and failed with "numba._devicearray failed to
    # import", exit 1 (a delay in the test above hit it one run in many; this hits it always)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(epmflow.__path__[0].rsplit(os.sep, 1)[0]), os.environ.get("PYTHONPATH", "")]))
    res = subprocess.run([sys.executable, "-c", _INTERRUPT_AN_IMPORT.format(name=module),
                          "run", "-o", "r.nc", "--no-progress"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120,
                         preexec_fn=_sigint_default)
    assert res.returncode == 130, res.stderr
    assert res.stderr.splitlines() == [
        "interrupted (SIGINT) before the run started or while its output was written: "
        "no output written"], res.stderr
    assert not any(tmp_path.iterdir())


def test_sigint_held_raises_at_the_end_of_the_block_and_restores_the_handler():
    from epmflow.cli import _sigint_held

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        reached = False
        with pytest.raises(KeyboardInterrupt):
            with _sigint_held():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.01)  # (the handler has run by now)
                reached = True
        assert reached
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        with _sigint_held():  # no signal: nothing raised
            pass
    finally:
        signal.signal(signal.SIGINT, previous)


# -- what is no longer ignored or wrong ------------------------------------------------------
def test_progress_false_in_a_file_is_kept_and_the_option_overrides_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c.toml").write_text("[run]\nprogress = false\n")
    small = [a for a in SMALL if a != "--no-progress"]
    res = runner.invoke(app, ["run", "c.toml", "-o", "a.nc", *small])
    assert res.exit_code == 0, res.output
    assert " tau [" not in res.stderr
    res = runner.invoke(app, ["run", "c.toml", "-o", "b.nc", "--progress", *small])
    assert res.exit_code == 0, res.output
    assert " tau [" in res.stderr


def test_defaults_and_full_dumps_are_not_refused(tmp_path):
    # `epmflow config > f.toml` writes every field (the [channel] table, shear_stress, ...):
    # it reads back for any protocol
    full = tmp_path / "full.toml"
    full.write_text(epmflow.default_config().to_toml())
    for protocol in ("shear_rate", "channel", "couette", "shear_stress", "oscillatory"):
        cfg = epmflow.load_config(full, [f"loading.protocol={protocol}"])
        assert cfg.loading.protocol == protocol
    res = runner.invoke(app, ["config", str(full), "--set", "lattice.lx=8"])
    assert res.exit_code == 0, res.output
    # the old [channel] names of [convection] fields apply to simple shear too
    old = tmp_path / "old.toml"
    old.write_text("[channel]\noffset_interval = 5.0\nconvection = true\n")
    cfg = epmflow.load_config(old)
    assert cfg.convection.offset_interval == 5.0


def test_plot_creates_missing_folders(tmp_path):
    cfg = epmflow.default_config().replace(lattice={"lx": 8, "ly": 8},
                                           run={"t_end": 1, "record_interval": 0.5,
                                                "progress": False})
    epmflow.simulate(cfg, output=tmp_path / "r.nc")
    out = tmp_path / "new" / "sub" / "r.svg"
    res = runner.invoke(app, ["plot", str(tmp_path / "r.nc"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert out.stat().st_size > 0


def test_sample_interval_is_the_one_sampled():
    cfg = epmflow.default_config().replace(lattice={"lx": 8, "ly": 8},
                                           run={"t_end": 0.1, "record_interval": 0.015,
                                                "snapshots": False, "progress": False})
    ds = epmflow.simulate(cfg)
    assert ds.attrs["sample_steps"] == 2
    assert ds.attrs["sample_interval"] == pytest.approx(0.02)
    assert ds.attrs["sample_interval_requested"] == 0.015
    assert ds.time.diff("time").values == pytest.approx(0.02)


def test_ctrl_c_while_an_extension_imports_is_an_interrupt_not_a_traceback(monkeypatch, capsys):
    """Ctrl-C while numba's C extension initialises surfaces as ``ImportError: numba.
    _devicearray failed to import`` with the KeyboardInterrupt as its context (seen once in
    the start-up test above): one line and 130 as for any Ctrl-C at start-up; an ImportError
    of its own is still raised."""
    import epmflow.cli as cli

    def interrupted_import():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ImportError("numba._devicearray failed to import") from None

    def broken_import():
        raise ImportError("no module named x")

    monkeypatch.setattr(cli, "app", interrupted_import)
    with pytest.raises(SystemExit) as exc:
        cli.main()
    assert exc.value.code == 130
    assert capsys.readouterr().err.startswith("interrupted (SIGINT)")
    monkeypatch.setattr(cli, "app", broken_import)
    with pytest.raises(ImportError, match="no module named x"):
        cli.main()
