"""Data safety (issue 22): no file runs code, every attribute of a checkpoint is checked, one
output rule for every command that writes, exclusive outputs, checkpoints that can be copied
and moved, damaged files of a sweep set aside and run again (docs/reliability.md)."""

import base64
import json
import os
import pickle
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import h5netcdf
import numpy as np
import pytest
from typer.testing import CliRunner

import epmflow
from epmflow import checkpoints
from epmflow.checkpoints import CheckpointError, data_dir, load_checkpoint
from epmflow.cli import app
from epmflow.io import OutputLock, OutputPathError, check_output, open_dataset
from epmflow.propagators import fft

runner = CliRunner()
SRC = Path(epmflow.__file__).parent


def small(lx=16, ly=16, **run):
    r = {"t_end": 20.0, "record_interval": 1.0, "snapshots": False, "progress": False,
         "checkpoint_wall_interval": 0.0}
    r.update(run)
    return epmflow.default_config().replace(lattice={"lx": lx, "ly": ly}, run=r,
                                            convection={"enabled": False})


class _Payload:
    """A pickle that creates ``path`` when it is unpickled (code from a file)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _evil(path) -> bytes:
    return pickle.dumps(_Payload(path))


def one_error_line(result) -> str:
    text = result.output
    assert "Traceback" not in text, text
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), text
    return lines[0]


# -- 1. no code from files ------------------------------------------------------------------

def test_the_payload_runs_when_unpickled(tmp_path):
    """(The test's own check: the planted pickle does execute code when unpickled, so the
    tests below that it is not executed can fail.)"""
    marker = tmp_path / "ran"
    pickle.loads(_evil(marker))
    assert marker.exists()


def test_nothing_is_unpickled_in_the_package():
    hits = [f"{p.relative_to(SRC)}:{i}" for p in SRC.rglob("*.py")
            for i, line in enumerate(p.read_text().splitlines(), 1)
            if re.search(r"\bimport pickle\b|\bpickle\.|\bcloudpickle\b|\bdill\b", line)]
    assert hits == []


def test_wisdom_is_fftw_text_and_round_trips():
    blob = fft.encode_wisdom((b"(fftw-3.3 wisdom a)", b"", b"(b)"))
    assert blob.startswith(b"epmflow-fftw-wisdom-1\n") and b"(fftw-3.3 wisdom a)" in blob
    assert fft.decode_wisdom(blob) == (b"(fftw-3.3 wisdom a)", b"", b"(b)")
    assert fft.decode_wisdom(b"") is None
    with pytest.raises(ValueError, match="truncated"):
        fft.decode_wisdom(blob[:-2])


def test_a_pickled_wisdom_cache_is_never_unpickled(tmp_path, monkeypatch):
    """The per-user cache of epmflow 0.3 and before was a pickle: a planted one (under its
    old name and under the new) is not executed."""
    marker = tmp_path / "ran"
    monkeypatch.setenv("EPMFLOW_CACHE_DIR", str(tmp_path))
    cache = fft._cache_file()
    assert cache.suffix == ".wisdom"
    cache.write_bytes(_evil(marker))
    cache.with_suffix(".pkl").write_bytes(_evil(marker))
    monkeypatch.setattr(fft, "_WISDOM_LOADED", False)
    fft._load_cached_wisdom()
    assert fft.import_wisdom(_evil(marker)) is False
    assert not marker.exists()


def _checkpoint(tmp_path, name="a", **run) -> Path:
    ck = tmp_path / f"{name}.ckpt.nc"
    epmflow.simulate(small(**run), checkpoint=ck)
    return ck


def _rehash(path: Path) -> None:
    """Recompute a checkpoint's checksum, as someone who edits it on purpose would."""
    with h5netcdf.File(path, "r+") as f:
        attrs = dict(f.attrs)
        arrays = {k: v[...] for k, v in f.variables.items()
                  if k.startswith(("state_", "part_"))}
        f.attrs["checkpoint_sha256"] = checkpoints._checkpoint_digest(arrays, attrs)


def test_a_planted_pickle_in_a_checkpoint_is_not_executed(tmp_path):
    """Before, the wisdom attribute was a base64 pickle outside the checksum: resuming a
    checkpoint someone sent you ran what it held. Now the wisdom is in the checksum (a
    planted pickle is refused) and, even with the checksum recomputed, never unpickled."""
    ck = _checkpoint(tmp_path)
    marker = tmp_path / "ran"
    with h5netcdf.File(ck, "r+") as f:
        f.attrs["fftw_wisdom"] = base64.b64encode(_evil(marker)).decode()
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(ck)
    _rehash(ck)
    load_checkpoint(ck)  # (read, the pickle ignored as data of another form)
    res = runner.invoke(app, ["resume", str(ck), "-o", str(tmp_path / "r.nc"), "--t-end",
                              "21", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert not marker.exists()


def test_every_attribute_is_in_the_checksum(tmp_path):
    ck = _checkpoint(tmp_path)
    with h5netcdf.File(ck, "r") as f:
        names = [k for k in f.attrs if k != "checkpoint_sha256"]
    assert {"fftw_wisdom", "checkpoint_time", "version_numpy", "title", "journal"} <= set(names)
    original = ck.read_bytes()
    for name in names:
        ck.write_bytes(original)
        with h5netcdf.File(ck, "r+") as f:
            value = f.attrs[name]
            f.attrs[name] = (value + "x") if isinstance(value, str) else value + 1
        expected = "format 5" if name == "checkpoint_format" else "checksum mismatch"
        with pytest.raises(CheckpointError, match=expected):
            load_checkpoint(ck)


def test_any_byte_flip_is_one_line_or_harmless(tmp_path):
    """30 single-byte flips spread over the file: each one a one-line CheckpointError (never
    a RuntimeError or a traceback), or, where the byte is not read (padding), the same
    state."""
    ck = _checkpoint(tmp_path)
    original = ck.read_bytes()
    ref = load_checkpoint(ck).snapshot.state
    refused = 0
    for k in range(30):
        data = bytearray(original)
        i = (k * len(data)) // 30 + 7
        data[i] ^= 0x5A
        ck.write_bytes(bytes(data))
        try:
            got = load_checkpoint(ck).snapshot.state
        except CheckpointError as err:
            assert "\n" not in str(err) and str(ck) in str(err)
            refused += 1
        else:
            np.testing.assert_array_equal(got.stress, ref.stress)
            assert got.step == ref.step
    assert refused >= 10


# -- 2. one output rule -----------------------------------------------------------------

SPEC = ('[base]\nlattice = {lx = 16, ly = 16}\nrun = {t_end = 1.0, record_interval = 0.5}\n'
        '[axes]\n"loading.shear_rate" = [0.1]\n[sweep]\noutput = "runs"\n')


def _inputs(tmp_path: Path) -> None:
    """Input files of every command (their content is never read before the refusal)."""
    for name in ("c.toml", "in.nc", "ch.nc", "fc.nc", "d.csv", "x.ckpt.nc", "old.nc"):
        (tmp_path / name).write_bytes(b"input " + name.encode())
    (tmp_path / "c.toml").write_text("[lattice]\nlx = 16\nly = 16\n")
    (tmp_path / "s.toml").write_text(SPEC)
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "status.json").write_text(json.dumps({"sweep": "1 run", "runs": {}}))
    (runs / "r.nc").write_bytes(b"a run of the sweep")


# (command line with OUT for the output; the input that OUT may not be)
COMMANDS = {
    "run": (["run", "c.toml", "-o", "OUT", "--no-progress"], "c.toml"),
    "channel": (["channel", "c.toml", "-o", "OUT", "--no-progress"], "c.toml"),
    "resume": (["resume", "x.ckpt.nc", "-o", "OUT", "--no-progress"], "x.ckpt.nc"),
    "flowcurve": (["flowcurve", "c.toml", "-o", "OUT", "--no-progress"], "c.toml"),
    "response": (["response", "--lx", "8", "--ly", "8", "-o", "OUT"], None),
    "analyze": (["analyze", "bulk", "ch.nc", "--flowcurve", "fc.nc", "-o", "OUT"], "ch.nc"),
    "analyze-flowcurve": (["analyze", "bulk", "ch.nc", "--flowcurve", "fc.nc", "-o", "OUT"],
                          "fc.nc"),
    "calibrate": (["calibrate", "d.csv", "--flowcurve", "fc.nc", "-o", "OUT"], "fc.nc"),
    "sweep-collect": (["sweep", "collect", "s.toml", "-o", "OUT"], "s.toml"),
    "animate": (["animate", "in.nc", "-o", "OUT", "--no-progress"], None),
    "plot": (["plot", "in.nc", "-o", "OUT"], "in.nc.png"),
}


def _invoke(tmp_path, monkeypatch, args, out, *extra):
    monkeypatch.chdir(tmp_path)
    return runner.invoke(app, [out if a == "OUT" else a for a in args] + list(extra))


def _snapshot(tmp_path):
    return {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_an_existing_file_is_replaced_only_with_overwrite(tmp_path, monkeypatch, command):
    """Before, flowcurve, response, analyze, calibrate, sweep collect, animate and plot
    replaced an existing file silently (flowcurve had no --overwrite at all)."""
    _inputs(tmp_path)
    args, _ = COMMANDS[command]
    out = "old.nc" if command not in ("animate", "plot") else "old.gif"
    if command == "plot":
        out = "old.png"
    (tmp_path / out).write_bytes(b"a result")
    if command == "resume":  # (resume reads its checkpoint to tell the same run's output)
        epmflow.simulate(small(t_end=2.0), checkpoint=tmp_path / "x.ckpt.nc")
    before = _snapshot(tmp_path)
    res = _invoke(tmp_path, monkeypatch, args, out)
    assert res.exit_code == 2, res.output
    line = one_error_line(res)
    assert out in line and ("exists" in line), line
    assert "--overwrite" in line
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("command", [c for c, (_, inp) in COMMANDS.items() if inp])
def test_an_input_is_never_an_output_even_with_overwrite(tmp_path, monkeypatch, command):
    """Before: analyze bulk ch.nc -o ch.nc turned the channel run into a bulk prediction,
    calibrate --flowcurve fc.nc -o fc.nc replaced the flow curve, sweep collect s.toml -o
    s.toml the sweep's own file."""
    _inputs(tmp_path)
    args, inp = COMMANDS[command]
    if command == "plot":
        (tmp_path / "in.nc.png").write_bytes(b"x")
        args = ["plot", "in.nc.png", "-o", "OUT"]
    before = _snapshot(tmp_path)
    res = _invoke(tmp_path, monkeypatch, args, inp, "--overwrite")
    assert res.exit_code == 2, res.output
    line = one_error_line(res)
    assert "is an input" in line or "image format" in line, line
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_file_of_a_sweep_folder_is_refused_even_with_overwrite(tmp_path, monkeypatch,
                                                                 command):
    """Before, sweep collect -o runs/<a run>.nc broke the sweep (status said done, run and
    collect failed)."""
    _inputs(tmp_path)
    args, _ = COMMANDS[command]
    out = "runs/r.nc" if command not in ("animate", "plot") else "runs/r.gif"
    if command == "plot":
        out = "runs/r.png"
    before = _snapshot(tmp_path)
    res = _invoke(tmp_path, monkeypatch, args, out, *(["--overwrite"] if command != "resume"
                                                       else []))
    assert res.exit_code == 2, res.output
    assert "sweep folder" in one_error_line(res)
    assert _snapshot(tmp_path) == before


def test_the_rule_is_one_helper(tmp_path):
    (tmp_path / "a").write_text("x")
    with pytest.raises(OutputPathError, match="exists; use --overwrite"):
        check_output(tmp_path / "a")
    assert check_output(tmp_path / "a", overwrite=True) == tmp_path / "a"
    with pytest.raises(OutputPathError, match="is an input"):
        check_output(tmp_path / "a", True, [tmp_path / "a"])
    os.link(tmp_path / "a", tmp_path / "b")  # (the same file by another name)
    with pytest.raises(OutputPathError, match="is an input"):
        check_output(tmp_path / "b", True, [tmp_path / "a"])
    with pytest.raises(OutputPathError, match="empty path"):
        check_output("")
    with pytest.raises(OutputPathError, match="is a directory"):
        check_output(tmp_path)


# -- 3. exclusive outputs -------------------------------------------------------------------

def test_a_second_run_on_the_same_path_is_refused_at_once(tmp_path):
    """Before, two runs with the same -o both ran and the second silently won (it was
    refused only once the first had written a checkpoint, by default after 5 minutes)."""
    out = tmp_path / "a.nc"
    with OutputLock({"output": out}):
        t0 = time.perf_counter()
        with pytest.raises(OutputPathError, match=f"output {out}: in use by another run"):
            epmflow.simulate(small(), output=tmp_path / "a.nc", overwrite=False)
        assert time.perf_counter() - t0 < 30
    assert not out.exists()
    epmflow.simulate(small(), output=out, overwrite=False)  # (released: free again)
    assert out.exists() and not OutputLock.lock_file(out).exists()


def test_a_second_process_is_refused_and_a_dead_ones_lock_is_taken_over(tmp_path):
    out = tmp_path / "b.nc"
    sets = ["--set", "lattice.lx=16", "--set", "lattice.ly=16", "--set", "run.t_end=1e6",
            "--set", "run.record_interval=10", "--no-progress"]
    first = subprocess.Popen([sys.executable, "-m", "epmflow.cli", "run", "-o", str(out),
                              *sets], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        lock = OutputLock.lock_file(out)
        deadline = time.time() + 120
        while time.time() < deadline and not lock.exists():
            time.sleep(0.1)
        assert json.loads(lock.read_text())["pid"] == first.pid
        res = runner.invoke(app, ["run", "-o", str(out), *sets])
        assert res.exit_code == 2
        assert f"pid {first.pid} on {socket.gethostname()}" in one_error_line(res)
    finally:
        first.send_signal(signal.SIGKILL)  # (no handler: the lock stays, stale)
        first.wait()
    assert lock.exists() and not out.exists()
    small_sets = [s.replace("1e6", "20") for s in sets]
    res = runner.invoke(app, ["run", "-o", str(out), *small_sets,
                              "--checkpoint", str(tmp_path / "c.ckpt.nc")])
    assert res.exit_code == 0, res.output
    assert not lock.exists()


def test_a_lock_of_another_host_is_reported_with_its_owner(tmp_path):
    out = tmp_path / "c.nc"
    lock = OutputLock.lock_file(out)
    lock.write_text(json.dumps({"host": "node-17", "pid": 4242, "time": "2026-12-20T10:00"}))
    with pytest.raises(OutputPathError, match="pid 4242 on node-17 since 2026-12-20T10:00.*"
                                              "if that run is gone, delete the lock file"):
        epmflow.simulate(small(), output=out)
    assert lock.exists() and not out.exists()


# -- 4. checkpoints that can be copied and moved -----------------------------------------

def _segmented(tmp_path) -> tuple[Path, np.ndarray]:
    """A checkpoint at t = 20 with two data segments (checkpoints at 10 and 20: MERGE = 4
    would merge four into one); the uninterrupted run to t = 40."""
    cfg = small(t_end=20.0, checkpoint_interval=10.0)
    ck = tmp_path / "a.ckpt.nc"
    epmflow.simulate(cfg, checkpoint=ck)
    assert len(list(data_dir(ck).iterdir())) >= 2
    full = epmflow.simulate(small(t_end=40.0))
    return ck, full.mean_stress_xy.values


def _folder_bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def test_a_copied_pair_resumes_and_leaves_the_original_intact(tmp_path):
    """Before, the copy named its data folder by the original's name: it wrote into and
    pruned the original's segments, which then could not resume."""
    a, full = _segmented(tmp_path)
    original = _folder_bytes(data_dir(a))
    b = tmp_path / "b.ckpt.nc"
    shutil.copy2(a, b)
    shutil.copytree(data_dir(a), data_dir(b))
    rb = epmflow.resume(b, t_end=40.0)
    assert _folder_bytes(data_dir(a)) == original
    ra = epmflow.resume(a, t_end=40.0)
    np.testing.assert_array_equal(rb.mean_stress_xy.values, full)  # bit for bit
    np.testing.assert_array_equal(ra.mean_stress_xy.values, full)


def test_a_renamed_pair_resumes(tmp_path):
    a, full = _segmented(tmp_path)
    c = tmp_path / "moved" / "c.ckpt.nc"
    c.parent.mkdir()
    os.replace(a, c)
    os.replace(data_dir(a), data_dir(c))
    np.testing.assert_array_equal(epmflow.resume(c, t_end=40.0).mean_stress_xy.values, full)


def test_a_checkpoint_copied_without_its_folder_never_touches_the_original(tmp_path):
    """The copy adopts (links) the segments it lists from the folder it names; its resume
    then writes and prunes its own folder only."""
    a, full = _segmented(tmp_path)
    original = _folder_bytes(data_dir(a))
    b = tmp_path / "b.ckpt.nc"
    shutil.copy2(a, b)
    rb = epmflow.resume(b, t_end=40.0)
    np.testing.assert_array_equal(rb.mean_stress_xy.values, full)
    assert _folder_bytes(data_dir(a)) == original
    np.testing.assert_array_equal(epmflow.resume(a, t_end=40.0).mean_stress_xy.values, full)


def test_a_checkpoint_moved_without_its_folder_says_what_to_move(tmp_path):
    a, _ = _segmented(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    moved = elsewhere / "a.ckpt.nc"
    os.replace(a, moved)
    with pytest.raises(CheckpointError, match="copy or move the two together"):
        load_checkpoint(moved)


# -- 6. damaged files in a sweep folder ----------------------------------------------------

def test_a_damaged_run_file_of_a_sweep_is_marked_set_aside_and_run_again(tmp_path):
    """Before, a truncated run file or pending checkpoint in a sweep folder gave a traceback
    and blocked the whole sweep."""
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.replace("[0.1]", "[0.1, 0.2]"))
    assert runner.invoke(app, ["sweep", "run", str(spec), "--workers", "1",
                               "--no-progress"]).exit_code == 0
    runs = tmp_path / "runs"
    outs = sorted(runs.glob("*.nc"))
    assert len(outs) == 2
    damaged = outs[0].read_bytes()[:300]
    outs[0].write_bytes(damaged)
    pending = runs / (outs[1].name.removesuffix(".nc") + ".ckpt.nc")
    outs[1].unlink()
    pending.write_bytes(b"not a checkpoint")  # (a pending run's checkpoint, damaged)
    res = runner.invoke(app, ["sweep", "status", str(spec)])
    assert res.exit_code == 0 and "Traceback" not in res.output, res.output
    assert "2 damaged" in res.output and res.output.count("damaged: ") == 2, res.output
    res = runner.invoke(app, ["sweep", "run", str(spec), "--workers", "1", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "2 run(s) done" in res.output
    assert (runs / (outs[0].name + ".damaged")).read_bytes() == damaged  # kept aside
    assert (runs / (pending.name + ".damaged")).read_bytes() == b"not a checkpoint"
    res = runner.invoke(app, ["sweep", "status", str(spec)])
    assert "2 done" in res.output and not re.search(r"\d damaged|damaged: ", res.output), \
        res.output
    assert open_dataset(outs[0]).attrs["stop_reason"] == "t_end"


# -- 5. inputs --------------------------------------------------------------------------

def test_simulate_takes_a_dict_of_tables_and_refuses_a_bad_one_in_one_line():
    """Before, simulate({...}) failed with an AttributeError traceback."""
    from epmflow.config import ConfigError

    ds = epmflow.simulate({"lattice": {"lx": 8, "ly": 8}, "run": {
        "t_end": 1.0, "record_interval": 0.5, "progress": False}})
    assert ds.sizes["x"] == 8
    with pytest.raises(ConfigError, match=r"^lattice\.refine: Input should be a valid integer"):
        epmflow.simulate({"lattice": {"refine": True}})
    with pytest.raises(ConfigError, match="must be an epmflow Config or a dict"):
        epmflow.simulate("c.toml")


def test_the_owner_of_every_protocol_field_is_declared_by_its_protocol():
    """Every [loading] field but the protocol and the shared shear_rate, and every
    protocol's table, is owned (Protocol.own_fields): a field added for a new protocol
    without its owner fails here."""
    from epmflow.config import LoadingConfig
    from epmflow.protocols import PROTOCOLS

    owned = {key for cls in PROTOCOLS.values() for key in cls.own_fields}
    shared = {"protocol", "shear_rate"}
    assert {f"loading.{k}" for k in LoadingConfig.model_fields if k not in shared} <= owned
    assert {"channel", "oscillatory", "startup", "relaxation"} <= owned


def test_a_checkpoint_of_format_3_still_resumes_and_its_pickle_is_not_read(tmp_path):
    """Format 3 (the version before this one): its checksum covered a list of attributes,
    its wisdom was a base64 pickle, its journal named the folder it was written with. It is
    read with its own checksum, its wisdom ignored (never unpickled), its segments found in
    the folder it names (here under another name: the copy adopts them), and it resumes to
    the uninterrupted run's numbers."""
    a, full = _segmented(tmp_path)
    marker = tmp_path / "ran"
    with h5netcdf.File(a, "r+") as f:
        f.attrs["checkpoint_format"] = 3
        f.attrs["fftw_wisdom"] = base64.b64encode(_evil(marker)).decode()
        attrs = dict(f.attrs)
        arrays = {k: v[...] for k, v in f.variables.items()
                  if k.startswith(("state_", "part_"))}
        f.attrs["checkpoint_sha256"] = checkpoints._checkpoint_digest(arrays, attrs, 3)
    old = tmp_path / "old.ckpt.nc"
    os.replace(a, old)  # (its journal still names a.ckpt.data)
    ck = load_checkpoint(old)
    assert ck.journal.folder == data_dir(old)
    np.testing.assert_array_equal(epmflow.resume(old, t_end=40.0).mean_stress_xy.values, full)
    assert not marker.exists()
    with h5netcdf.File(old, "r") as f:
        assert f.attrs["checkpoint_format"] == checkpoints.CHECKPOINT_FORMAT  # rewritten
