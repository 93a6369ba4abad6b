"""The cores a run counts are the ones its process may use (its CPU affinity and its cgroup CPU
quota), not the node's.

On a batch system's allocation of a few cores of a large node, ``os.cpu_count()`` counts the
whole node: a process pinned to one core planned two FFT threads (level on an idle core, up to
1.5x slower where another process shares it: docs/performance.md), and a sweep without
``--workers`` would start one worker per core of the node on the few cores it has.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from epmflow.propagators import fft as fft_module

LINUX_AFFINITY = hasattr(os, "sched_setaffinity")


def test_automatic_fft_threads_follow_the_affinity_not_the_node(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 128)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {5}, raising=False)
    assert fft_module.available_cores() == 1
    assert fft_module._auto_threads(256 * 256) == 1
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    assert fft_module.available_cores() == 4
    assert fft_module._auto_threads(256 * 256) == 2  # (two at most: docs/performance.md)
    assert fft_module._auto_threads(32 * 32) == 1  # (one below 64 x 64, whatever the cores)


def fake_cgroups(monkeypatch, tmp_path, proc: str, files: dict[str, str]):
    """A /proc/self/cgroup of text ``proc`` and a /sys/fs/cgroup of ``files``."""
    root = tmp_path / "cgroup"
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    (tmp_path / "proc").write_text(proc)
    monkeypatch.setattr(fft_module, "_CGROUP_ROOT", root)
    monkeypatch.setattr(fft_module, "_PROC_CGROUP", tmp_path / "proc")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)


V1 = "12:cpu,cpuacct:/\n1:name=systemd:/\n"


@pytest.mark.parametrize("proc, files, limit", [
    # cgroup v2, a container limited to one CPU (docker --cpus=1): the group's own cpu.max
    ("0::/job.slice/run\n", {"job.slice/run/cpu.max": "100000 100000\n"}, 1),
    ("0::/\n", {"cpu.max": "150000 100000\n"}, 2),  # 1.5 CPUs: rounded up, as dask does
    ("0::/\n", {"cpu.max": "max 100000\n"}, None),  # no quota
    # a hybrid host: v1 lines first, the v2 group on the line "0::"
    ("1:name=systemd:/\n0::/a\n", {"a/cpu.max": "200000 100000\n"}, 2),
    # cgroup v1
    (V1, {"cpu/cpu.cfs_quota_us": "100000\n", "cpu/cpu.cfs_period_us": "100000\n"}, 1),
    (V1, {"cpu,cpuacct/cpu.cfs_quota_us": "300000\n",
          "cpu,cpuacct/cpu.cfs_period_us": "100000\n"}, 3),
    (V1, {"cpu/cpu.cfs_quota_us": "-1\n", "cpu/cpu.cfs_period_us": "100000\n"}, None),
    ("", {}, None),  # nothing to read (not Linux, or no cgroup mount)
])
def test_a_cgroup_cpu_quota_bounds_the_cores(monkeypatch, tmp_path, proc, files, limit):
    """A container's CPU quota leaves every core in the affinity: the automatic FFT threads,
    the ensemble's lanes and a sweep's default workers count the quota's CPUs, rounded up."""
    sweep = pytest.importorskip("epmflow.sweep")
    fake_cgroups(monkeypatch, tmp_path, proc, files)
    assert fft_module.cgroup_cpu_limit() == limit
    cores = 4 if limit is None else min(4, limit)
    assert fft_module.available_cores() == cores
    assert fft_module._auto_threads(256 * 256) == min(2, cores)
    assert sweep.default_workers() == cores


def test_a_one_cpu_container_plans_one_fft_thread(monkeypatch, tmp_path):
    """The planned transforms themselves (the automatic choice resolved), under a v2 quota of
    one CPU with four cores in the affinity."""
    fake_cgroups(monkeypatch, tmp_path, "0::/\n", {"cpu.max": "100000 100000\n"})
    assert fft_module.RealFFT((2, 128, 128)).threads == 1


@pytest.mark.skipif(not LINUX_AFFINITY, reason="needs os.sched_setaffinity (Linux)")
def test_a_process_pinned_to_one_core_plans_one_thread_and_starts_one_worker():
    """A real process restricted to one core (as ``taskset -c 0``) on a machine of more: its
    automatic FFT plans have one thread, and a sweep's local cluster one worker."""
    script = textwrap.dedent("""
        import os
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        from epmflow.propagators.fft import RealFFT, available_cores
        from epmflow.sweep import default_workers, local_client
        print("cores", available_cores(), os.cpu_count())
        print("threads", RealFFT((2, 128, 128)).threads)
        print("workers", default_workers())
        with local_client() as client:
            print("cluster", len(client.scheduler_info()["workers"]))
        """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=180)
    assert out.returncode == 0, out.stderr
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines())
    assert lines["cores"].split()[0] == "1"
    assert lines["threads"] == "1"
    assert lines["workers"] == "1"
    assert lines["cluster"] == "1"


def test_a_run_records_the_fft_threads_it_ran_on(monkeypatch):
    import epmflow

    cfg = epmflow.default_config().replace(lattice={"lx": 64, "ly": 64},
                                           run={"t_end": 0.05, "progress": False,
                                                "record_interval": 0.05})
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3}, raising=False)
    assert epmflow.simulate(cfg).attrs["fft_threads"] == 1
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2}, raising=False)
    assert epmflow.simulate(cfg).attrs["fft_threads"] == 2
    one = cfg.replace(run={"fft_threads": 1})
    assert epmflow.simulate(one).attrs["fft_threads"] == 1


def test_a_resume_plans_the_threads_its_checkpoint_ran_on(tmp_path, monkeypatch):
    """Checkpointed where the automatic choice is two threads (64 x 64, two cores), resumed
    in a process that may use one core: the resumed run plans two threads, as the run did
    (plans for one and for two threads may round differently), and equals the straight run
    bit for bit; ``run.fft_threads`` set in the configuration still wins, and a checkpoint
    without the attribute (older versions) leaves the choice automatic."""
    import epmflow
    from epmflow.checkpoints import load_checkpoint

    cfg = epmflow.default_config().replace(
        lattice={"lx": 64, "ly": 64}, loading={"shear_rate": 0.05},
        run={"t_end": 6.0, "progress": False, "record_interval": 1.0})
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    straight = epmflow.simulate(cfg)
    ck = tmp_path / "a.ckpt.nc"
    epmflow.simulate(cfg.replace(run={"t_end": 3.0}), checkpoint=ck)
    assert load_checkpoint(ck).snapshot.fft_threads == 2
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0}, raising=False)
    assert epmflow.Simulation(cfg).propagator.fft_threads == 1  # (a fresh run plans one)
    resumed = epmflow.resume(ck, t_end=6.0, new_checkpoint=tmp_path / "b.ckpt.nc")
    assert resumed.attrs["fft_threads"] == 2
    for name in straight.data_vars:
        if name != "wall_seconds":
            np.testing.assert_array_equal(resumed[name].values, straight[name].values,
                                          err_msg=name)
    snap = load_checkpoint(ck).snapshot
    explicit = epmflow.Simulation(cfg.replace(run={"fft_threads": 1}), snapshot=snap)
    assert explicit.propagator.fft_threads == 1
    snap.fft_threads = None
    assert epmflow.Simulation(cfg, snapshot=snap).propagator.fft_threads == 1
