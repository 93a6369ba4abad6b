"""Plot functions draw the data they are given (checked on the Artists), on any Axes."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from epmflow.plotting import channel as chplot  # noqa: E402
from epmflow.plotting import plot_flow_curve, plot_series  # noqa: E402


def fake_channel(width=10, grad_p=0.12):
    y = np.arange(width) + 0.5
    sigma = grad_p * (y - width / 2)
    v = -(0.25 * width**2 - (y - width / 2) ** 2) * 0.01
    ds = xr.Dataset({
        "line_stress_xy": ("y", sigma), "velocity_mean": ("y", v),
        "shear_rate_mean": ("y", 0.1 * sigma), "fluidity": ("y", np.full(width, 0.1)),
        "line_plastic_fraction": ("y", np.abs(sigma)),
        "shear_rate_fluctuation": ("y", 0.01 + 0 * y),
        "yield_angle_mean": ("y", 0 * y), "yield_angle_std": ("y", 1 + np.abs(sigma)),
        "yield_count": ("y", 10 + 0 * y),
        "max_velocity": ("time", np.linspace(1, 2, 5)),
    }, coords={"y": y, "time": np.arange(5.0)})
    ds.attrs.update(wall_stress=grad_p * width / 2, walls="boundary", profile_start_time=0.0,
                    channel_width=float(width))
    return ds


def test_velocity_profile_plot_shows_speed_minus_max():
    ds = fake_channel()
    fig, ax = plt.subplots()
    out = chplot.plot_velocity_profile(ds, ax=ax)
    assert out is ax
    x, yv = ax.lines[0].get_data()
    speed = np.abs(ds.velocity_mean.values)
    np.testing.assert_allclose(yv, speed - speed.max())
    np.testing.assert_allclose(x, ds.y)
    plt.close(fig)


def test_other_channel_plots_draw_their_variables():
    ds = fake_channel()
    fig, axes = plt.subplots(2, 3)
    chplot.plot_yield_angles(ds, ax=axes[0, 0], sigma_d=0.134)
    chplot.plot_max_velocity(ds, ax=axes[0, 1])
    chplot.plot_shear_rate_fluctuation([ds, ds], ax=axes[0, 2])
    from epmflow.analysis.cooperativity import plastic_fraction_vs_fluidity
    from epmflow.plotting import cooperativity as cplot

    cplot.plot_plastic_vs_fluidity(plastic_fraction_vs_fluidity([ds]), ax=axes[1, 0])
    cplot.plot_fluctuation_vs_fluidity(ds, ax=axes[1, 1])
    fc = xr.Dataset({"stress": ("shear_rate", [0.14, 0.2, 0.4]),
                     "stress_sem": ("shear_rate", [0.001, 0.001, 0.002])},
                    coords={"shear_rate": [1e-4, 1e-2, 0.1]})
    cplot.plot_local_flow_curve(ds, fc, ax=axes[1, 2])
    np.testing.assert_allclose(axes[0, 1].lines[0].get_ydata(), np.linspace(1, 2, 5) / 1.5)
    assert len(axes[0, 2].lines) == 2
    np.testing.assert_allclose(np.sort(axes[1, 0].lines[0].get_ydata()),
                               np.sort(ds.line_plastic_fraction.values))
    np.testing.assert_allclose(axes[1, 2].lines[0].get_xdata(), np.abs(ds.shear_rate_mean))
    plt.close(fig)


def test_series_and_flow_curve_plots():
    t = np.arange(1, 11.0)
    run = xr.Dataset({"strain": ("time", 0.01 * t, {"units": "1"}),
                      "mean_stress_xy": ("time", 0.1 * t), "plastic_fraction": ("time", 0 * t)},
                     coords={"time": t})
    ax = plot_series(run)
    np.testing.assert_allclose(ax.lines[0].get_ydata(), 0.1 * t)
    rates = np.geomspace(1e-3, 1, 4)
    fc = xr.Dataset({"stress": ("shear_rate", 0.1 * (1 + (10 * rates) ** 0.5)),
                     "stress_sem": ("shear_rate", 0.001 + 0 * rates)},
                    coords={"shear_rate": rates})
    fc.attrs.update(hb_sigma_d=0.1, hb_tau_hb=10.0, hb_n=0.5, hb_n_err=0.01, hb_rate_min=1e-3,
                    hb_rate_max=1.0)
    ax = plot_flow_curve(fc)
    x, yv = ax.lines[0].get_data()  # the fit line
    np.testing.assert_allclose(yv, 0.1 * (1 + (10 * x) ** 0.5))
    assert ax.get_xscale() == "log"
    plt.close("all")


@pytest.mark.parametrize("fn", [chplot.plot_velocity_profile, chplot.plot_shear_rate_fluctuation])
def test_new_axes_when_none(fn):
    """Without an Axes the function opens one new figure and draws the profile there."""
    plt.close("all")
    ax = fn(fake_channel())
    assert plt.get_fignums() == [ax.figure.number]
    assert ax.figure.axes == [ax]
    assert len(ax.lines) + len(ax.collections) >= 1
    plt.close("all")
