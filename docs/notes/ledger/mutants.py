# ruff: noqa: E501  (the mutants are lines of code, quoted whole)
"""The step ledger's mutants (docs/conformance.md): each edit applied to a scratch worktree of
the repository (run it from that worktree's root, never from a checkout with work in progress:
it restores each file with git checkout), the fast conformance and ledger tests run, the first
failure printed.

    python docs/notes/ledger/mutants.py [n1 n2 ...]
"""

import os
import subprocess
import sys
import time

M = [
    (
        "n6b",
        "a hook accepted by a stepper that cannot take it (jump provides every need)",
        "src/epmflow/steppers/jump.py",
        "    provides = frozenset()  # many steps in one jump: no hook",
        "    provides = frozenset({'every_step', 'writes_stress', 'adds_sources', 'row_plastic_rates', 'moves_rows', 'draws'})",
    ),
    (
        "n6c",
        "the rule itself accepts any hook",
        "src/epmflow/hooks/base.py",
        "    return all(h.needs <= provides for h in hook_types)",
        "    return True",
    ),
    (
        "n1",
        "1 % strain error in the thinned steps (close_step of a step with sources)",
        "src/epmflow/steppers/thinned/steps.py",
        "            close_step(ledger, drive, dt, n_after, inv_n, seg.mean_xx[0], seg.mean_xy[0],\n                       pl_rate, seg.energy[0])",
        "            close_step(ledger, drive, 1.01 * dt, n_after, inv_n, seg.mean_xx[0], seg.mean_xy[0],\n                       pl_rate, seg.energy[0])",
    ),
    (
        "n2",
        "1 % strain error in the jumps (their close_drift)",
        "src/epmflow/steppers/jump.py",
        "                n_plastic, inv_n)",
        "                n_plastic, inv_n)\n    ledger.strain[0] += 0.01 * dt * steps * drive.imposed_rate",
    ),
    (
        "n3",
        "1 % strain error in the sparse steps only",
        "src/epmflow/steppers/sparse.py",
        "        euler_update_sites(lat, work, par, drive, draws, ledger, sites)\n        done += 1",
        "        euler_update_sites(lat, work, par, drive, draws, ledger, sites)\n        ledger.strain[0] += 0.01 * par.dt * drive.imposed_rate\n        done += 1",
    ),
    (
        "n4",
        "1 % strain error in the GPU path (NumPy twin)",
        "src/epmflow/steppers/gpu.py",
        'f[N_TOTALS] += c["dt"] * c["drive"].strain_rate(pl_rate)',
        'f[N_TOTALS] += 1.01 * c["dt"] * c["drive"].strain_rate(pl_rate)',
    ),
    (
        "n5",
        "a running sum off by one step (close_drift closes k - 1 steps' sums)",
        "src/epmflow/ledger.py",
        "    for q in range(q0 + 1, q0 + k + 1):\n        s.steps[0] += 1.0",
        "    for q in range(q0 + 1, q0 + k):\n        s.steps[0] += 1.0",
    ),
    (
        "n6",
        "a hook accepted by a stepper that cannot take it (thinned provides every need)",
        "src/epmflow/steppers/thinned/stepper.py",
        '    provides = frozenset({"row_plastic_rates", "moves_rows", "draws"})',
        '    provides = frozenset({"row_plastic_rates", "moves_rows", "draws", "every_step", "writes_stress"})',
    ),
    (
        "n7",
        "convection skipped in the thinned steps",
        "src/epmflow/steppers/thinned/stepper.py",
        "        if self._convection:\n            return self._convection[0].arrays(), True",
        "        if False:\n            return self._convection[0].arrays(), True",
    ),
    (
        "n8",
        "1 % strain error in the dense steps (euler_update_sites' close)",
        "src/epmflow/dynamics.py",
        "    close_step(ledger, drive, dt, n_plastic, inv_n, sum_xx * inv_n, sum_xy * inv_n, pl_rate,",
        "    close_step(ledger, drive, 1.01 * dt, n_plastic, inv_n, sum_xx * inv_n, sum_xy * inv_n, pl_rate,",
    ),
]
only = sys.argv[1:]
for name, what, path, a, b in M:
    if only and name not in only:
        continue
    s = open(path).read()
    assert a in s, (name, a)
    open(path, "w").write(s.replace(a, b, 1))
    t0 = time.time()
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-x",
            "-q",
            "-p",
            "no:logging",
            "tests/test_conformance.py",
            "tests/test_ledger.py",
        ],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": "src", "PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/root")},
    )
    subprocess.run(["git", "checkout", path])
    failed = [l for l in r.stdout.splitlines() if l.startswith("FAILED")]
    print(
        name,
        what,
        "| exit",
        r.returncode,
        "|",
        failed[0] if failed else r.stdout.splitlines()[-1],
        f"({time.time() - t0:.0f} s)",
        flush=True,
    )
