"""Same seed, two versions of epmflow: does every stepping path take the same trajectory?

Runs fixed configurations through each path (dense, sparse, thinned, jumps, creep, the
channel with both wall placements) in chunks of varying size and saves the final states;
``--compare`` prints, case by case, whether two such files are bitwise equal. Public API only
(``Simulation``, ``advance``), so an older checkout runs it too:

    PYTHONPATH=/path/to/old/src python benchmarks/compare_versions.py old.npz
    python benchmarks/compare_versions.py new.npz
    python benchmarks/compare_versions.py --compare old.npz new.npz

FFTW chooses its plans by measurement and caches their wisdom per user, so two versions (or
two machines) may transform with different plans and round differently: ``--fft scipy``
takes that out of the comparison. Run each version twice and compare the second runs: the
first run after numba compiles the kernels rounds in the last bit differently from later
ones (docs/model.md, "Determinism and restarts").
"""

from __future__ import annotations

import argparse

import numpy as np

import epmflow

Simulation = epmflow.Simulation


def _run(cfg, run):
    """``[run]``: no progress bar, and (where the version has the field) the automatic paths
    from the first step (``run.auto_after_updates = 0``), as versions before the field step;
    a case that sets the field itself is skipped by those versions."""
    if "auto_after_updates" in type(cfg.run).model_fields:
        run = {"auto_after_updates": 0, **run}
    return {"progress": False, **run}


def shear(rate, n=24, **run):
    cfg = epmflow.default_config()
    extra = {"convection": {"enabled": False}} if "convection" in type(cfg).model_fields else {}
    return cfg.replace(
        lattice={"lx": n, "ly": n},
        loading={"shear_rate": rate},
        run=_run(cfg, run),
        **extra,
    )


def channel(ly, walls, kernel=None, **run):
    """``kernel``: ``[channel] wall_kernel`` (None: the default, so that older versions,
    which lack the field, run the case too)."""
    table = {"transient": 5.0, "walls": walls}
    if kernel is not None:
        table["wall_kernel"] = kernel
    cfg = epmflow.default_config("channel")
    return cfg.replace(
        lattice={"lx": 32, "ly": ly},
        loading={"wall_stress": 0.4 if ly == 10 else 0.5},
        run=_run(cfg, run),
        channel=table,
    )


OFF = {"thinned_max_plastic": 0, "sparse_max_plastic": 0}
#: name -> (configuration builder, steps); a builder an older version cannot run (a field
#: it lacks) is skipped there
CASES = {
    "dense_1e-2": (lambda: shear(1e-2, **OFF), 3000),
    "sparse_1e-2": (lambda: shear(1e-2, thinned_max_plastic=0, sparse_max_plastic=10**6), 3000),
    "auto_1e-3": (lambda: shear(1e-3), 20000),
    # the default: the automatic paths after the first 10^6 site updates (1737 steps here)
    "auto_after_1e-3": (lambda: shear(1e-3, auto_after_updates=10**6), 20000),
    "auto_3e-3_rect": (
        lambda: shear(3e-3).replace(lattice={"lx": 24, "ly": 12, "refine": 1}),
        20000,
    ),
    "thin_all_1e-2": (lambda: shear(1e-2, thinned_max_plastic=10**6), 3000),
    # several cache blocks of the elementwise passes, two FFT threads (by size)
    "dense_128_1e-2": (lambda: shear(1e-2, n=128, **OFF), 1000),
    "jump_1e-3": (lambda: shear(1e-3, thinned_max_plastic=0, event_driven=True), 20000),
    "creep_0.45": (
        lambda: shear(1e-2).replace(loading={"protocol": "shear_stress", "shear_stress": 0.45}),
        5000,
    ),
    "creep_0.45_dense": (
        lambda: shear(1e-2, **OFF).replace(
            loading={"protocol": "shear_stress", "shear_stress": 0.45}
        ),
        5000,
    ),
    "channel": (lambda: channel(10, "boundary"), 3000),
    "channel_dense": (lambda: channel(10, "boundary", sparse_max_plastic=0), 3000),
    "channel_centre": (lambda: channel(12, "centre"), 3000),
    # a per-row material that repeats the scalars (the per-site kernels, same trajectory)
    "dense_rows_1e-2": (
        lambda: shear(1e-2, **OFF).replace(material={"rows": {"sigma_y": [1.0] * 24}}),
        3000,
    ),
    "dense_tau_rows_1e-2": (
        lambda: shear(1e-2, **OFF).replace(material={"rows": {"tau": [1.0] * 24}}),
        3000,
    ),
    "channel_dense_lattice": (
        lambda: channel(10, "boundary", "lattice", sparse_max_plastic=0),
        3000,
    ),
    "channel_centre_lattice": (lambda: channel(12, "centre", "lattice"), 3000),
    "channel_centre_dense": (lambda: channel(12, "centre", sparse_max_plastic=0), 3000),
    "channel_centre_dense_lattice": (
        lambda: channel(12, "centre", "lattice", sparse_max_plastic=0),
        3000,
    ),
    # convection in simple shear (the hook's kernels: dense, and inside thinned segments)
    "conv_dense_1e-2": (
        lambda: shear(1e-2, **OFF).replace(convection={"enabled": True}),
        3000,
    ),
    "conv_auto_1e-3": (lambda: shear(1e-3).replace(convection={"enabled": True}), 20000),
    # time-dependent drives
    "osc_auto": (
        lambda: shear(1e-2).replace(loading={"protocol": "oscillatory",
                                             "strain_amplitude": 0.2}),
        3000,
    ),
    "startup_auto": (
        lambda: shear(1e-3).replace(loading={"protocol": "startup"}),
        20000,
    ),
}
FIELDS = ("stress", "plastic", "clock", "totals", "strain", "cursor", "line_disp", "row_shift",
          "step", "offset")


def run_all(path: str, fft: str | None = None) -> None:
    """``fft``: the ``run.fft_backend`` of every case (``"scipy"``: plans that do not depend on
    FFTW's measurements or its wisdom cache, for comparing versions whose plans may differ)."""
    out = {}
    for name, (build, steps) in CASES.items():
        try:
            cfg = build()
        except ValueError as err:  # pydantic's ValidationError is a ValueError
            print(f"{name:16s} skipped: {str(err).splitlines()[-2].strip()}")
            continue
        if fft is not None:
            cfg = cfg.replace(run={"fft_backend": fft})
        sim = Simulation(cfg)
        done, i = 0, 0
        while done < steps:
            done += sim.advance(min((1, 7, 64, 500)[i % 4], steps - done))
            i += 1
        sim.sync_host()
        st = sim.state
        totals = sim.totals if hasattr(sim, "totals") else sim.stats
        values = (
            st.stress,
            st.plastic,
            st.clock,
            totals,
            np.array(st.strain),
            np.array(sim.pool.cursor[0]),
            st.line_displacement,
            st.row_shift,
            np.array(st.step),
            np.array(st.convection_offset),
        )
        for field, value in zip(FIELDS, values, strict=True):
            out[f"{name}/{field}"] = np.array(value, copy=True)
        print(f"{name:16s} steps {sim.path_steps}")
    np.savez(path, **out)
    print(f"wrote {path}")


def compare(a_path: str, b_path: str) -> None:
    a, b = np.load(a_path), np.load(b_path)
    names_b = {k.split("/")[0] for k in b.files}
    for name in dict.fromkeys(k.split("/")[0] for k in a.files):
        if name not in names_b:
            print(f"{name:16s} only in {a_path}")
            continue
        diffs = []
        for field in FIELDS:
            if f"{name}/{field}" not in a.files or f"{name}/{field}" not in b.files:
                continue
            x, y = a[f"{name}/{field}"], b[f"{name}/{field}"]
            if field == "totals":  # the sums both versions keep (a newer one adds sums)
                n = min(x.size, y.size)
                x, y = x[:n], y[:n]
            if x.shape != y.shape or not np.array_equal(x, y):
                d = (
                    np.abs(x.astype(float) - y.astype(float)).max()
                    if x.shape == y.shape
                    else np.inf
                )
                diffs.append(f"{field} {d:.2g}")
        print(f"{name:16s} {'bitwise equal' if not diffs else 'differs: ' + ', '.join(diffs)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("output", nargs="?", default="paths.npz")
    ap.add_argument("--compare", nargs=2, metavar=("A", "B"))
    ap.add_argument("--fft", choices=("scipy", "pyfftw"), default=None,
                    help="FFT backend of every case (scipy: no FFTW planning or wisdom)")
    args = ap.parse_args()
    if args.compare:
        compare(*args.compare)
    else:
        run_all(args.output, args.fft)


if __name__ == "__main__":
    main()
