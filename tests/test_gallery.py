"""The examples gallery (examples/gallery, rendered in the docs site by sphinx-gallery)
executes as written: each script draws its figures and its key numbers are in range."""

import math
import runpy
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

GALLERY = Path(__file__).resolve().parents[1] / "examples" / "gallery"


def _finite(x):
    return isinstance(x, float) and math.isfinite(x)


CHECKS = {  # the key numbers each script leaves in its namespace, and what they must be
    "plot_flow_curve": lambda ns: (0.05 < ns["fit"].sigma_d < 0.5 and 0.2 < ns["fit"].n < 1.5
                                   and (ns["ds"].stress.diff("shear_rate") > 0).all()),
    "plot_channel": lambda ns: (0 < ns["plug_half_width"] < 6 and _finite(ns["xi0"])
                                and ns["xi0"] > 0
                                and all(float(abs(r.velocity_mean).max()) > 0
                                        for r in ns["runs"])),
    "plot_oscillatory": lambda ns: (
        float(ns["sweep"].storage_modulus[0]) > float(ns["sweep"].loss_modulus[0])
        and float(ns["sweep"].storage_modulus[-1]) < float(ns["sweep"].loss_modulus[-1])
        and 0.05 < ns["crossover_strain"] < 2.0),
    "plot_startup_relaxation": lambda ns: (0 < ns["overshoot"] < 1.0
                                           and 0 < ns["residual_stress"]
                                           < ns["stress_before"]),
    "plot_calibration": lambda ns: (1 < ns["stress_scale"] < 1e3
                                    and 1e-4 < ns["time_scale"] < 10
                                    and ns["scales"].rms_relative_residual < 0.3),
    "plot_dask_sweep": lambda ns: (len(ns["result"].done) == 6 and not ns["result"].failed
                                   and (ns["stress"][1:] > ns["stress"][:-1]).all()),
}


@pytest.mark.parametrize("name", sorted(CHECKS))
def test_gallery_script_runs_and_its_numbers_are_in_range(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    plt.close("all")
    ns = runpy.run_path(str(GALLERY / f"{name}.py"), run_name="__main__")
    assert plt.get_fignums(), "no figure drawn"
    for num in plt.get_fignums():
        fig = plt.figure(num)
        fig.savefig(tmp_path / f"fig{num}.png", dpi=60)
        assert (tmp_path / f"fig{num}.png").stat().st_size > 1000
    plt.close("all")
    assert CHECKS[name](ns), {k: v for k, v in ns.items() if isinstance(v, float)}


def test_every_gallery_script_is_checked():
    assert sorted(p.stem for p in GALLERY.glob("plot_*.py")) == sorted(CHECKS)
