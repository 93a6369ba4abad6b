"""Single-event response Datasets and their plots (paper Figs. 1, 3, 4): structure, values,
and the data the plots draw."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from epmflow.analysis.response import (  # noqa: E402
    single_event_response,
    wall_self_response_profile,
)
from epmflow.plotting.response import (  # noqa: E402
    plot_displacement,
    plot_response_map,
    plot_wall_profile,
)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.mark.parametrize("geometry", ["periodic", "channel"])
def test_single_event_dataset_structure_and_values(geometry):
    ds = single_event_response(geometry, lx=16, ly=12, row=3, col=5, component="xy",
                               refine=2)
    assert dict(ds.sizes) == {"y": 12, "x": 16}
    for name in ("eps_xx", "eps_xy", "u_x", "u_y"):
        assert ds[name].dims == ("y", "x")
        assert {"units", "long_name"} <= set(ds[name].attrs)
    assert ds["eps_xy"].attrs["units"] == "1" and ds["u_x"].attrs["units"] == "a"
    for c in ("x", "y"):
        assert ds[c].attrs["units"] == "a" and "long_name" in ds[c].attrs
    np.testing.assert_array_equal(ds["y"], np.arange(12) + 0.5)
    np.testing.assert_array_equal(ds["x"], np.arange(16) + 0.5)
    for key in ("geometry", "lx", "ly", "row", "col", "component", "refine", "walls"):
        assert key in ds.attrs
    assert (ds.attrs["geometry"], ds.attrs["row"], ds.attrs["col"]) == (geometry, 3, 5)
    # a shear event relaxes its own block; the streamline mean of the shear is uniform
    assert -0.6 < float(ds["eps_xy"][3, 5]) < -0.4
    xmean = ds["eps_xy"].mean("x").values
    np.testing.assert_allclose(xmean, xmean[0], atol=1e-15)


@pytest.mark.parametrize("geometry,values", [
    # self, the next three blocks along x, the diagonal neighbour at distance (2, 2)
    ("periodic", (-0.517028, 0.076976, 0.063611, 0.032987, -0.035608)),
    ("channel", (-0.520720, 0.073616, 0.061040, 0.031670, -0.038615)),
])
def test_single_event_values_sum_rule_and_symmetry(geometry, values):
    """Numbers a wrong kernel changes: a unit shear event on 16 x 16 (refine 2) at block
    (8, 8): the quadrupole's values (positive along x, negative on the diagonal), the sum rule
    sum eps_xy = -1 (the macroscopic strain is fixed: G(0) = -1, and the channel's walls fix
    it too), sum eps_xx = 0, and the mirror symmetries of a shear inclusion (in the periodic
    lattice about both axes through the event and its diagonal; between walls only about x,
    the event being half a block off the channel's centre)."""
    ds = single_event_response(geometry, lx=16, ly=16, row=8, col=8, refine=2)
    e, x = ds["eps_xy"].values, ds["eps_xx"].values
    ux, uy = ds["u_x"].values, ds["u_y"].values
    np.testing.assert_allclose([e[8, 8], e[8, 9], e[8, 10], e[8, 11], e[10, 10]], values,
                               atol=2e-6)
    assert e.sum() == pytest.approx(-1.0, abs=1e-12) and abs(x.sum()) < 1e-12

    def mirror_x(a):  # i -> 16 - i about column 8
        return a[:, 1:][:, ::-1]

    def mirror_y(a):
        return a[1:][::-1]

    np.testing.assert_allclose(mirror_x(e), e[:, 1:], atol=1e-15)
    np.testing.assert_allclose(mirror_x(x), -x[:, 1:], atol=1e-15)
    np.testing.assert_allclose(mirror_x(uy), -uy[:, 1:], atol=1e-15)
    if geometry == "periodic":
        np.testing.assert_allclose(mirror_y(e), e[1:], atol=1e-15)
        np.testing.assert_allclose(e, e.T, atol=1e-15)
        np.testing.assert_allclose(mirror_y(ux), -ux[1:], atol=1e-15)
    else:  # no slip: the wall rows barely move
        assert np.abs(ux[[0, -1]]).max() < 0.07 * np.abs(ux).max()


def test_single_event_defaults_and_errors():
    ds = single_event_response("channel", lx=8, ly=7, component="xx", refine=2, walls="centre")
    assert (ds.attrs["row"], ds.attrs["col"], ds.attrs["walls"]) == (3, 4, "centre")
    assert ds.attrs["wall_positions"] == [0.5, 6.5]
    with pytest.raises(ValueError):
        single_event_response("sphere", 8, 8)
    with pytest.raises(ValueError):
        single_event_response("periodic", 8, 8, component="yy")
    with pytest.raises(ValueError):
        single_event_response("periodic", 8, 8, row=9)


def test_wall_profile_dataset_pins_the_wall_enhancement():
    ds = wall_self_response_profile(lx=64, ly=32, refine=2)
    assert ds["ratio"].dims == ("y",) and ds["distance"].attrs["units"] == "a"
    np.testing.assert_allclose(ds["distance"][:3], [0.5, 1.5, 2.5])
    np.testing.assert_allclose(ds["ratio"][:3], [1.4276, 1.1190, 1.0478], atol=2e-4)
    old = wall_self_response_profile(lx=64, ly=32, refine=2, wall_kernel="lattice")
    np.testing.assert_allclose(old["ratio"][:3], [1.3943, 1.1420, 1.0526], atol=2e-4)
    assert old.attrs["wall_kernel"] == "lattice"
    assert ds.attrs["bulk"] == pytest.approx(-0.517925, abs=1e-6)
    np.testing.assert_allclose(ds["self_response"] / ds.attrs["bulk"], ds["ratio"])
    centre = wall_self_response_profile(lx=32, ly=17, refine=2, walls="centre")
    np.testing.assert_allclose(centre["distance"][:3], [0.0, 1.0, 2.0])
    assert float(centre["ratio"][1]) > float(centre["ratio"][2]) > 1.0


def test_plot_response_map_draws_the_normalised_masked_field():
    ds = single_event_response("channel", lx=24, ly=10, row=2, col=12, refine=2)
    for comp in ("xy", "xx"):
        ax = plot_response_map(ds, component=comp)
        img = ax.images[0].get_array()
        local = abs(float(ds["eps_xy"][2, 12]))
        assert img.mask[2, 12] and img.mask.sum() == 1
        np.testing.assert_allclose(img.filled(0.0)[~img.mask],
                                   (ds[f"eps_{comp}"].values / local)[~img.mask])
        vmin, vmax = ax.images[0].get_clim()
        assert vmin == -vmax > -np.inf
        walls = sorted(line.get_ydata()[0] for line in ax.lines)
        assert walls == [0.0, 10.0]
    with pytest.raises(ValueError):
        plot_response_map(ds, component="yy")


def test_plot_wall_profile_draws_the_lower_half():
    ds = wall_self_response_profile(lx=32, ly=12, refine=1)
    fig, ax = plt.subplots()
    assert plot_wall_profile(ds, ax=ax) is ax
    x, y = ax.lines[0].get_data()
    np.testing.assert_allclose(x, ds["distance"][:6])
    np.testing.assert_allclose(y, ds["ratio"][:6])
    assert y[0] > 1.25 and ax.lines[1].get_ydata()[0] == 1.0


def test_plot_displacement_draws_magnitude_directions_and_walls():
    ds = single_event_response("channel", lx=32, ly=16, row=4, col=16, refine=2)
    ax = plot_displacement(ds, step=2)
    np.testing.assert_allclose(ax.images[0].get_array(), np.hypot(ds["u_x"], ds["u_y"]))
    quiver = ax.collections[0]
    ux, uy = ds["u_x"].values[::2, ::2], ds["u_y"].values[::2, ::2]
    mag = np.hypot(ux, uy)
    np.testing.assert_allclose(quiver.U.reshape(ux.shape), ux / mag, atol=1e-12)
    np.testing.assert_allclose(quiver.V.reshape(uy.shape), uy / mag, atol=1e-12)
    assert sorted(line.get_ydata()[0] for line in ax.lines) == [0.0, 16.0]
    # the largest displacement is at the event
    j, i = np.unravel_index(np.argmax(np.hypot(ds["u_x"], ds["u_y"]).values), (16, 32))
    assert abs(j - 4) <= 1 and abs(i - 16) <= 1
