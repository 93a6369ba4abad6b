"""Configuration: paper defaults, TOML round trip, one-line errors naming the field."""

import tomllib

import pytest

from epmflow.config import Config, ConfigError, default_config, load_config


def test_defaults_are_the_papers():
    cfg = Config()
    m = cfg.material
    assert (m.mu, m.tau, m.sigma_y) == (1.0, 1.0, 1.0)
    assert (m.sigma_uy, m.x_loc, m.x_res) == (0.17, 0.249, 1.66)
    assert cfg.run.dt == 0.01
    assert cfg.lattice.refine == 2  # the paper's 2 x 2 subblocks
    assert default_config().loading.protocol == "shear_rate"


def test_toml_round_trip(tmp_path):
    cfg = default_config().replace(lattice={"lx": 40}, run={"seed": 12, "wall_time": 3.5})
    path = tmp_path / "c.toml"
    path.write_text(cfg.to_toml())
    assert load_config(path) == cfg
    assert tomllib.loads(cfg.to_toml())["lattice"]["lx"] == 40


def test_file_fields_override_package_defaults(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[lattice]\nlx = 16\n")
    cfg = load_config(path)
    assert cfg.lattice.lx == 16 and cfg.lattice.ly == Config().lattice.ly


def test_overrides():
    cfg = load_config(None, ["lattice.lx=32", "loading.protocol=shear_stress",
                             "run.t_end=5e2", "run.snapshots=false"])
    assert cfg.lattice.lx == 32 and cfg.loading.protocol == "shear_stress"
    assert cfg.run.t_end == 500.0 and cfg.run.snapshots is False


@pytest.mark.parametrize(
    ("override", "field", "fragment"),
    [
        ("lattice.lx=-4", "lattice.lx", "greater than or equal to 2"),
        ("run.dt=0.2", "run.dt", "<= 0.1 tau"),
        ("lattice.bogus=1", "lattice.bogus", "allowed: lx, ly, refine"),
        ("material.x_loc=nan", "material.x_loc", "finite"),
        ("material.mu=inf", "material.mu", "finite"),
        ("lattice.ly=\"wide\"", "lattice.ly", "valid integer"),
        ("loading.protocol=\"bogus\"", "loading.protocol", "shear_rate"),
        ("flowcurve.rates=[1e-3, -1]", "flowcurve", "positive"),
    ],
)
def test_invalid_input_one_line_naming_the_field(override, field, fragment):
    with pytest.raises(ConfigError) as err:
        load_config(None, [override])
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(field)
    assert fragment in msg


def test_bad_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[lattice\nlx=3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="unknown table"):
        load_config(None, ["nosuch.field=1"])


def test_convection_switch_accepts_true_false_auto_only():
    from epmflow.config import ConfigError, load_config

    for value, expected in (('"auto"', "auto"), ("true", True), ("false", False)):
        assert load_config(None, [f"convection.enabled={value}"]).convection.enabled == expected
    for value in ('"sometimes"', "1", '"yes"'):
        with pytest.raises(ConfigError, match=r'^convection.enabled: must be true, false or '
                                              r'"auto"'):
            load_config(None, [f"convection.enabled={value}"])


def test_channel_refine_1_needs_the_lattice_kernel():
    """refine 1 channels are refused with the continuum wall kernel (grid-scale near-wall far
    field, docs/walls.md section 12) and kept with the lattice kernel (earlier runs)."""
    with pytest.raises(ValueError, match="lattice.refine: a channel needs refine >= 2"):
        load_config(None, ["loading.protocol=channel", "lattice.refine=1"])
    cfg = load_config(None, ["loading.protocol=channel", "lattice.refine=1",
                             'channel.wall_kernel="lattice"'])
    assert cfg.lattice.refine == 1 and cfg.channel.wall_kernel == "lattice"
    assert load_config(None, ["lattice.refine=1"]).lattice.refine == 1  # periodic: fine
