"""Validated run configuration (pydantic), loaded from TOML.

Tables and fields are a public interface (scripts, sweeps and other tools rely on them):

``[lattice]`` ``lx``, ``ly``, ``refine``; ``[material]`` ``mu``, ``tau``, ``sigma_y``,
``sigma_uy``, ``x_loc``, ``x_res``; ``[loading]`` ``protocol`` (the names of the protocol
registry, :data:`epmflow.protocols.PROTOCOLS`) and its parameters; ``[run]`` ``dt``,
``t_end``, ``seed``, the recording options and the stepping paths; ``[convection]`` the
coarse-grained convection (simple shear and channels); one table per protocol that needs
one: ``[channel]`` (channel and Couette), ``[oscillatory]``, ``[startup]``, ``[relaxation]``,
``[flowcurve]`` (the flow-curve protocol).
Every field has a default, from the paper where it gives one. Unknown keys, wrong types, NaN
and infinities are rejected; :func:`format_validation_error` turns the first problem into a
single line that names the field and what is allowed (a table of the wrong type: ``lattice:
must be a table``; never the whole table or configuration). Centre walls need an even
``lattice.refine`` and ``ly >= 3``; wall noise (``[channel] noise_fraction`` and
``noise_amplitude`` both > 0) needs protocol ``channel``, centre walls and at least one source
per wall. :func:`load_config` reads files as UTF-8 (``FILE: not
UTF-8 text``) and refuses fields that the run's protocol would ignore
(:func:`check_protocol_fields`: ``loading.shear_stress``, ``loading.grad_p``,
``loading.wall_stress``, ``loading.wall_velocity`` and ``[channel]`` in a run of another
protocol, ``wall_stress`` next to ``grad_p``), when the user gave them a value other than
the default; ``Config`` itself accepts them, so full dumps (``to_toml``) always read back.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import tomli_w
from pydantic import (
    BaseModel,
    ConfigDict,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic import Field as _PydanticField

from .material import SITE_FIELDS
from .propagators.channel import WALL_KERNELS, WALLS
from .protocols import PROTOCOLS as _PROTOCOL_REGISTRY

__all__ = [
    "Config",
    "LatticeConfig",
    "MaterialConfig",
    "LoadingConfig",
    "RunConfig",
    "FlowCurveConfig",
    "ChannelConfig",
    "load_config",
    "default_config",
    "apply_overrides",
    "format_validation_error",
    "ConvectionConfig",
    "OscillatoryConfig",
    "StartupConfig",
    "RelaxationConfig",
    "CouetteCellConfig",
    "ConfigError",
    "PROTOCOLS",
    "check_protocol_fields",
    "commented_toml",
    "protocol_tables",
    "FIELD_UNITS",
]

PROTOCOLS = tuple(_PROTOCOL_REGISTRY)  # the registry's names (epmflow.protocols)
ProtocolName = Literal[PROTOCOLS]  # type: ignore[valid-type]
WallPlacement = Literal[WALLS]  # type: ignore[valid-type]
WallKernel = Literal[WALL_KERNELS]  # type: ignore[valid-type]


def Field(default: Any = ..., *, units: str, **kwargs: Any) -> Any:  # noqa: N802
    """:func:`pydantic.Field` with the field's ``units`` in its metadata
    (``json_schema_extra``), so that every consumer (the commented ``epmflow config``, a
    sweep's axes, the docs) reads them from the field itself (:func:`field_units`)."""
    return _PydanticField(default, json_schema_extra={"units": units}, **kwargs)


def field_units(key: str) -> str:
    """The units of the configuration field ``key`` (``"loading.shear_rate"`` ->
    ``"1/tau"``), from its metadata; ``"-"`` for switches, names and counts."""
    table, _, name = key.partition(".")
    info = Config.model_fields[table].annotation.model_fields[name]
    return info.json_schema_extra["units"]


class _Table(BaseModel):
    # strict: no bool for a number (lattice.refine = true is not 1), no string or number for
    # a bool (run.snapshots = "yes" is not true), no string for a number; an int for a float
    # is fine
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_assignment=True,
                              strict=True)


class LatticeConfig(_Table):
    """``[lattice]``: the block lattice."""

    lx: int = Field(64, ge=2, le=16384, description="blocks along x (flow direction)",
                    units='blocks')
    ly: int = Field(64, ge=2, le=16384,
                    description="blocks along y (gradient direction; the channel width)",
                    units='blocks')
    refine: int = Field(2, ge=1, le=4,
                        description="subblocks per block edge for the propagator "
                                    "(1: one point per block; 2: the paper's 2 x 2)",
                        units='subblocks per edge')


class MaterialConfig(_Table):
    """``[material]``: model units tau = sigma_y = mu = 1; the paper's emulsion fit."""

    mu: float = Field(1.0, gt=0, description="shear modulus", units='sigma_y (stress)')
    tau: float = Field(1.0, gt=0, description="duration of a plastic event", units='tau (time)')
    sigma_y: float = Field(1.0, gt=0, description="yield stress", units='sigma_y (stress)')
    sigma_uy: float = Field(0.17, ge=0, description="threshold for yielding and recovery",
                            units='sigma_y (stress)')
    x_loc: float = Field(0.249, gt=0, description="activation temperature of yielding",
                         units='sigma_y (stress)')
    x_res: float = Field(1.66, gt=0, description="activation temperature of recovery",
                         units='sigma_y (stress)')
    rows: dict[str, list[float]] = Field(
        default_factory=dict, description="per-row profiles (lattice.ly values, row 0 first) "
                                          "of sigma_y, sigma_uy, x_loc, x_res, tau, replacing "
                                          "the scalar: rows = { sigma_y = [0.5, 1.0, ...] }",
                                         units='as the scalars')
    sites: str = Field("", description="netCDF file of per-block arrays (dims y, x) named "
                                       "sigma_y, sigma_uy, x_loc, x_res, tau (any of them; "
                                       "they replace the scalars and the rows)", units='file path')

    @field_validator("rows")
    @classmethod
    def _rows(cls, value: dict[str, list[float]]) -> dict[str, list[float]]:
        for name, values in value.items():
            if name not in SITE_FIELDS:
                raise ValueError(f"{name}: not a per-row field; allowed: "
                                 f"{', '.join(SITE_FIELDS)}")
            low = 0.0 if name == "sigma_uy" else None
            if any(not math.isfinite(v) or (v < 0 if low == 0.0 else v <= 0) for v in values):
                raise ValueError(f"{name}: values must be finite and "
                                 f"{'>= 0' if low == 0.0 else '> 0'}")
        return value

    @field_validator("sites")
    @classmethod
    def _sites(cls, value: str) -> str:
        if value and not Path(value).is_file():
            raise ValueError("no such file")
        return value


class LoadingConfig(_Table):
    """``[loading]``: the protocol and its drive."""

    protocol: ProtocolName = Field(
        "shear_rate", description="; ".join(f"{k}: {v.summary}"
                                            for k, v in _PROTOCOL_REGISTRY.items()), units='-')
    shear_rate: float = Field(0.01, gt=0, description="imposed shear rate (1/tau)", units='1/tau')
    shear_stress: float = Field(0.6, ge=0, description="imposed shear stress (creep)",
                                units='sigma_y')
    wall_stress: float = Field(0.48, ge=0,
                               description="channel: shear stress at the walls, "
                                           "|grad_p| * ly / 2", units='sigma_y')
    grad_p: float | None = Field(None, description="channel: pressure gradient dp/dx "
                                                   "(overrides wall_stress when set); the "
                                                   "initial stress is grad_p (y - ly/2)",
                                 units='sigma_y per block')
    strain_amplitude: float = Field(0.05, gt=0, description="oscillatory: strain amplitude "
                                                             "gamma_0 of gamma_0 sin(omega t)",
                                    units='strain (1)')
    angular_frequency: float = Field(0.1, gt=0, description="oscillatory: angular frequency "
                                                             "omega (1/tau)", units='1/tau')
    wall_velocity: float = Field(0.12, gt=0, description="couette: velocity of the upper wall "
                                                          "(blocks/tau; the lower one at "
                                                          "rest; mean shear rate "
                                                          "wall_velocity / width)",
                                 units='blocks/tau')
    stress_rate: float = Field(1e-3, gt=0, description="stress_ramp: rate at which the imposed "
                                                        "shear stress rises from the initial "
                                                        "state's (sigma_y/tau)",
                               units='sigma_y/tau')
    stress_max: float | None = Field(None, gt=0, description="stress_ramp: the shear stress "
                                                              "held once reached (none: it "
                                                              "rises until the run ends)",
                                     units='sigma_y')


class RunConfig(_Table):
    """``[run]``: time stepping, stop conditions, recording."""

    dt: float = Field(0.01, gt=0, description="time step (<= 0.1 tau; the paper: <= 0.01 tau)",
                      units='tau')
    t_end: float = Field(1000.0, gt=0, description="simulated time at which the run stops",
                         units='tau')
    seed: int = Field(0, ge=0, lt=2**63, description="seed of the random generator", units='-')
    max_steps: int | None = Field(None, ge=1, description="stop after this many steps",
                                  units='steps')
    wall_time: float | None = Field(None, gt=0, description="stop after this many seconds",
                                    units='s (wall clock)')
    record_interval: float = Field(10.0, gt=0,
                                   description="sampling interval of the recorded series "
                                               "(each sample is the mean over the interval)",
                                   units='tau')
    snapshots: bool = Field(True, description="store the fields at every sample time", units='-')
    checkpoint_interval: float | None = Field(None, gt=0,
                                              description="simulated time between checkpoints",
                                              units='tau')
    checkpoint_wall_interval: float = Field(300.0, ge=0, description="wall seconds between "
                                                                     "checkpoints (0: none "
                                                                     "by wall time; 300 s "
                                                                     "costs well under 1 % "
                                                                     "of a run, "
                                                                     "docs/reliability.md)",
                                            units='s (wall clock)')
    checkpoint_min_seconds: float = Field(0.0, ge=0, description="skip a periodic checkpoint "
                                                                "when the last one is more "
                                                                "recent than this (wall "
                                                                "seconds; 0: never skip)",
                                          units='s (wall clock)')
    progress: bool = Field(True, description="show a progress bar", units='-')
    fft_backend: Literal["auto", "pyfftw", "scipy"] = Field("auto", description="FFT library",
                                                            units='-')
    fft_threads: int = Field(0, ge=0, le=64, description="FFT threads (0: by lattice size), "
                                                         "which also share the dense update "
                                                         "(from 2 x 8192 blocks, 128 x 128); "
                                                         "an ensemble's "
                                                         "threads (0: the cores)",
                             units='threads')
    sparse_max_plastic: int = Field(-1, ge=-1, description="most plastic blocks for the "
                                                            "sparse step (-1: the measured "
                                                            "crossover; 0: always dense)",
                                    units='plastic blocks (a count)')
    thinned_max_plastic: int = Field(-1, ge=-1, description="most plastic blocks for thinned "
                                                             "steps (statistically exact, lazy "
                                                             "far field; -1: by lattice size; "
                                                             "0: off)",
                                     units='plastic blocks (a count)')
    auto_after_updates: int = Field(
        1_000_000, ge=0, units='site updates (lattice sites x steps)',
        description="the automatic sparse and thinned paths (their -1) wait for this many "
                    "site updates or auto_after_steps steps, the fewer: a shorter run steps "
                    "densely and compiles none of their kernels (0: no wait)")
    auto_after_steps: int = Field(2000, ge=0, units='steps',
                                  description="the most steps the automatic paths wait "
                                              "(auto_after_updates; 0: no wait)")
    event_driven: bool = Field(False, description="with thinned steps off: jump to the next "
                                                  "activation when no block is plastic "
                                                  "(simple shear; the trajectory may depend "
                                                  "on the run's chunking at round-off level)",
                               units='-')
    backend: Literal["cpu", "gpu"] = Field("cpu", description="where the dense step runs: "
                                                              "cpu, or gpu (CuPy, optional)",
                                           units='-')


class OscillatoryConfig(_Table):
    """``[oscillatory]``: recording and analysis of oscillatory shear (protocol
    ``oscillatory``; amplitude and frequency in ``[loading]``)."""

    samples_per_cycle: int = Field(64, ge=8, le=4096,
                                   description="recorded samples per period (replaces "
                                               "run.record_interval for this protocol)",
                                   units='samples')
    transient_cycles: float = Field(2.0, ge=0, description="periods discarded before the "
                                                            "moduli are measured", units='periods')
    harmonics: list[int] = Field(default_factory=lambda: [1, 3, 5], min_length=1,
                                 description="odd harmonics fitted together (1 is always "
                                             "included)", units='orders n')

    @field_validator("harmonics")
    @classmethod
    def _odd(cls, value: list[int]) -> list[int]:
        if any(h < 1 or h % 2 == 0 for h in value):
            raise ValueError("must be odd positive integers")
        return value


class StartupConfig(_Table):
    """``[startup]``: start-up shear at ``[loading] shear_rate`` after a rest (protocol
    ``startup``)."""

    initial_state: str = Field("", description="checkpoint whose stresses and plastic states "
                                                "are the initial state (fresh clocks); empty: "
                                                "stress-free", units='file path')
    waiting_time: float = Field(0.0, ge=0, description="rest at zero shear rate before "
                                                        "shearing starts (aging)", units='tau')
    sample_strain: float = Field(0.005, gt=0, description="strain between recorded samples "
                                                           "(replaces run.record_interval)",
                                 units='strain (1)')

    @field_validator("initial_state")
    @classmethod
    def _exists(cls, value: str) -> str:
        if value and not Path(value).is_file():
            raise ValueError("no such file")
        return value


class RelaxationConfig(_Table):
    """``[relaxation]``: shear at ``[loading] shear_rate`` up to a strain, then rate 0
    (protocol ``relaxation``)."""

    preshear_strain: float = Field(4.0, gt=0, description="strain of the pre-shear, after "
                                                           "which the rate is set to 0",
                                   units='strain (1)')
    sample_interval: float = Field(1.0, gt=0, description="time between recorded samples "
                                                           "(replaces run.record_interval)",
                                   units='tau')


class ConvectionConfig(_Table):
    """``[convection]``: coarse-grained convection (paper: section "Coarse-grained
    convection"), in simple shear and between walls."""

    enabled: bool | Literal["auto"] = Field(
        "auto", description="shift rows by whole blocks as their streamline moves: true, "
                            "false, or auto (as the paper: on between walls, off in simple "
                            "shear, whose fitted flow curve omits it)", units='-')
    random_offset: bool = Field(True, description="random displacement offset common to all "
                                                  "streamlines (no artificial pinning)", units='-')
    offset_interval: float = Field(10.0, gt=0, description="time between redraws of the "
                                                           "common offset", units='tau')

    @field_validator("enabled", mode="before")
    @classmethod
    def _switch(cls, value):
        if value == "auto" or isinstance(value, bool):
            return value
        raise ValueError('must be true, false or "auto"')


_MOVED_TO_CONVECTION = {"convection": "enabled", "random_offset": "random_offset",
                        "offset_interval": "offset_interval"}


def _from_channel_table(old: str, value):
    """A ``[channel]`` value of epmflow 0.1 as the ``[convection]`` one: there,
    ``convection = true`` convected channels only (simple shear never was), which is
    ``enabled = "auto"``."""
    if old == "convection" and value is True:
        return "auto"
    return value


class ChannelConfig(_Table):
    """``[channel]``: flow between no-slip walls (protocols ``channel`` and ``couette``)."""

    walls: WallPlacement = Field(
        "boundary", description="no-slip walls on the lattice edges (boundary) or on the "
                                "centre lines of wall rows of inert blocks (centre)", units='-')
    wall_kernel: WallKernel = Field(
        "continuum", description="wall terms of the propagator: continuum (wall compliance "
                                 "and wall-force strain of the continuum, spectrum kept in "
                                 "[-1, 0]; second order) or lattice (cut at the lattice's "
                                 "sine modes, the kernel before issue 11; first-order "
                                 "far-field error next to the walls); see docs/walls.md", units='-')
    shear_rate_window: float = Field(1.0, gt=0, description="averaging window of the local "
                                                            "shear rate field", units='tau')
    transient: float = Field(100.0, ge=0, description="time-averaged profiles accumulate "
                                                      "from this time on", units='tau')
    restore_homogeneity: bool = Field(True, description="restore the linear streamline "
                                                        "stress profile each step", units='-')
    fluidity_min_stress: float = Field(0.01, ge=0, description="rows whose streamline stress "
                                                               "is smaller get no fluidity "
                                                               "(NaN)", units='sigma_y')
    noise_fraction: float = Field(0.0, ge=0, le=1,
                                  description="fraction of the blocks of each wall row that "
                                              "are fictitious plastic sources (the paper: "
                                              "1/3; 0: no wall noise)", units='fraction (1)')
    noise_amplitude: float = Field(0.0, ge=0,
                                   description="plastic stress rate |s_xy| = 2 mu |eps_pl_dot_xy|"
                                               " of each source, along its wall's shear (the "
                                               "paper: 4.5; 0: no wall noise)", units='sigma_y/tau')
    noise_reshuffle_interval: float = Field(0.0, ge=0,
                                            description="time between redraws of the sources "
                                                        "(0: never)", units='tau')
    body_force: list[float] = Field(
        default_factory=list, description="channel: body force f per row (lattice.ly values, "
                                          "row 0 first) replacing the uniform pressure "
                                          "gradient: the row stresses follow d sigma_xy / dy "
                                          "= -f (empty: f = -grad_p)",
        units='sigma_y per block')


class CouetteCellConfig(_Table):
    """``[couette_cell]``: the wide-gap Couette cell (protocol ``couette_cell``; the walls
    and profiles of ``[channel]``)."""

    inner_radius: float = Field(32.0, gt=0, description="radius R_i of the inner cylinder "
                                                        "(row 0 is next to it; the mean "
                                                        "stress of the row at distance y "
                                                        "from it is wall_stress (R_i / (R_i "
                                                        "+ y))^2)", units='blocks')
    drive: Literal["wall_stress", "wall_velocity"] | None = Field(
        None, description="which [loading] field drives the inner cylinder: wall_stress "
                          "(torque control) or wall_velocity (rotation-rate control); unset: "
                          "the one of them that the file or --set gives", units='-')


class FlowCurveConfig(_Table):
    """``[flowcurve]``: the steady-state flow-curve protocol (imposed shear rates)."""

    rates: list[float] = Field(
        default_factory=lambda: [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0],
        min_length=1, description="imposed shear rates (1/tau)", units='1/tau')
    seeds: int = Field(1, ge=1, le=1000, description="independent runs per rate", units='runs')
    strain_total: float = Field(6.0, gt=0, description="strain at which each run stops",
                                units='strain (1)')
    strain_transient: float = Field(2.0, ge=0,
                                    description="strain discarded as the start-up transient",
                                    units='strain (1)')
    samples: int = Field(400, ge=20, description="recorded samples per run", units='samples')
    min_duration: float = Field(200.0, ge=0,
                                description="shortest run in time: at high rates the strain "
                                            "window would span only a few correlation "
                                            "times (tau)", units='tau')
    fit_rate_min: float | None = Field(None, gt=0, description="lowest rate in the HB fit",
                                       units='1/tau')
    fit_rate_max: float | None = Field(None, gt=0, description="highest rate in the HB fit",
                                       units='1/tau')

    @model_validator(mode="after")
    def _check(self):
        if any(not (r > 0 and math.isfinite(r)) for r in self.rates):
            raise ValueError("rates must be positive finite numbers")
        if self.strain_transient >= self.strain_total:
            raise ValueError("strain_transient must be below strain_total")
        return self


class Config(_Table):
    """The whole configuration of a run."""

    lattice: LatticeConfig = _PydanticField(default_factory=LatticeConfig)
    material: MaterialConfig = _PydanticField(default_factory=MaterialConfig)
    loading: LoadingConfig = _PydanticField(default_factory=LoadingConfig)
    run: RunConfig = _PydanticField(default_factory=RunConfig)
    convection: ConvectionConfig = _PydanticField(default_factory=ConvectionConfig)
    channel: ChannelConfig = _PydanticField(default_factory=ChannelConfig)
    oscillatory: OscillatoryConfig = _PydanticField(default_factory=OscillatoryConfig)
    startup: StartupConfig = _PydanticField(default_factory=StartupConfig)
    relaxation: RelaxationConfig = _PydanticField(default_factory=RelaxationConfig)
    flowcurve: FlowCurveConfig = _PydanticField(default_factory=FlowCurveConfig)
    couette_cell: CouetteCellConfig = _PydanticField(default_factory=CouetteCellConfig)

    @model_validator(mode="before")
    @classmethod
    def _moved_fields(cls, data):
        """``[channel] convection``, ``random_offset``, ``offset_interval`` (epmflow 0.1)
        are ``[convection] enabled``, ``random_offset``, ``offset_interval``."""
        if not isinstance(data, dict) or not isinstance(data.get("channel"), dict):
            return data
        moved = _MOVED_TO_CONVECTION
        if not any(k in data["channel"] for k in moved):
            return data
        data = dict(data)
        channel = dict(data["channel"])
        conv = dict(data.get("convection") or {})
        for old, new in moved.items():
            if old in channel:
                value = _from_channel_table(old, channel.pop(old))
                if new in conv and conv[new] != value:
                    raise ValueError(f"channel.{old} (the old name of convection.{new}) and "
                                     f"convection.{new} disagree")
                conv[new] = value
        data["channel"] = channel
        data["convection"] = conv
        return data

    @model_validator(mode="before")
    @classmethod
    def _cell_drive(cls, data):
        """A couette_cell without ``[couette_cell] drive`` is driven by the one of
        ``loading.wall_stress`` and ``loading.wall_velocity`` that the data gives."""
        if isinstance(data, dict):
            data = dict(data)  # (never the caller's dicts)
            if isinstance(data.get("couette_cell"), dict):
                data["couette_cell"] = dict(data["couette_cell"])
            data = infer_cell_drive(data, data.get("loading"), strict=False)
        return data

    @model_validator(mode="after")
    def _check(self):
        tau = min(self.material.rows.get("tau", [self.material.tau]) or [self.material.tau])
        if self.run.dt > 0.1 * tau:
            where = " (the smallest of material.rows.tau)" if "tau" in self.material.rows else ""
            raise ValueError(f"run.dt must be <= 0.1 tau = {0.1 * tau:g}{where} "
                             f"(got {self.run.dt:g})")
        for name, values in self.material.rows.items():
            if len(values) != self.lattice.ly:
                raise ValueError(f"material.rows.{name}: needs lattice.ly = {self.lattice.ly} "
                                 f"values, one per row (got {len(values)})")
        if self.run.record_interval < self.run.dt:
            raise ValueError("run.record_interval must be >= run.dt")
        body = self.channel.body_force
        if body and self.loading.protocol != "channel":
            raise ValueError(f"channel.body_force: only used by protocol channel (this run: "
                             f"{self.loading.protocol})")
        if body and len(body) != self.lattice.ly:
            raise ValueError(f"channel.body_force: needs lattice.ly = {self.lattice.ly} "
                             f"values, one per row (got {len(body)})")
        if self.loading.protocol == "couette_cell":
            if self.couette_cell.drive is None:
                raise ValueError(CELL_DRIVE_NEEDED)
            if not self.channel.restore_homogeneity:
                raise ValueError("channel.restore_homogeneity: a couette_cell imposes its "
                                 "stress profile every step (it is the drive); it cannot be "
                                 "false")
        if (self.loading.protocol == "oscillatory"
                and 2 * math.pi / self.loading.angular_frequency < 8 * self.run.dt):
            raise ValueError(f"loading.angular_frequency: the period 2 pi / omega must span at "
                             f"least 8 time steps (omega <= {math.pi / (4 * self.run.dt):g})")
        return self

    @model_validator(mode="after")
    def _walls(self):
        """Centre walls (propagators.channel.wall_grid): the walls run through the wall rows'
        centres, which must lie on subblock boundaries, and two wall rows need a medium.
        Wall noise (hooks.wallnoise) lives on the inert wall rows of a pressure-driven
        channel with centre walls."""
        cc = self.channel
        if cc.noise_fraction > 0 and cc.noise_amplitude > 0:
            if self.loading.protocol != "channel":
                raise ValueError(f"channel.noise_fraction: wall noise needs protocol "
                                 f'"channel" (got {self.loading.protocol})')
            if cc.walls != "centre":
                raise ValueError('channel.noise_fraction: wall noise needs channel.walls = '
                                 '"centre" (its sources are blocks of the inert wall rows)')
            if round(cc.noise_fraction * self.lattice.lx) < 1:
                raise ValueError(f"channel.noise_fraction: {cc.noise_fraction:g} of "
                                 f"lattice.lx = {self.lattice.lx} blocks is no source")
        geometry = _PROTOCOL_REGISTRY[self.loading.protocol].geometry
        if (geometry == "channel" and cc.walls == "boundary" and self.lattice.refine == 1
                and cc.wall_kernel == "continuum"):
            raise ValueError("lattice.refine: a channel needs refine >= 2 (got 1): at refine 1 "
                             "the response next to a wall is grid-scale noise, up to 4 times "
                             "the continuum one (docs/walls.md, section 12); channel."
                             'wall_kernel = "lattice" keeps refine 1 to reproduce earlier runs')
        if geometry != "channel" or self.channel.walls != "centre":
            return self
        if self.lattice.refine % 2:
            raise ValueError(f'lattice.refine: channel.walls = "centre" needs an even refine '
                             f"(got {self.lattice.refine}): the walls run through the wall "
                             "rows' centres, which must lie on subblock boundaries")
        if self.lattice.ly < 3:
            raise ValueError(f'lattice.ly: channel.walls = "centre" needs ly >= 3 (two wall '
                             f"rows and the medium; got {self.lattice.ly})")
        return self

    def revalidated(self) -> Config:
        """This configuration validated again as a whole (:class:`ConfigError` if it is
        invalid): fields assigned from Python (``cfg.run.dt = 5.0``) are checked alone, not
        against each other; a :class:`~epmflow.simulation.Simulation` calls this before it
        starts."""
        try:
            return Config.model_validate(self.model_dump())
        except ValidationError as err:
            raise ConfigError(format_validation_error(err)) from None

    # -- conversions ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (None fields dropped, as TOML has no null)."""
        return self.model_dump(exclude_none=True)

    def to_toml(self) -> str:
        """The configuration as TOML text; ``load_config`` reads it back unchanged."""
        return tomli_w.dumps(self.to_dict())

    def replace(self, **tables: dict[str, Any]) -> Config:
        """A validated copy with some fields changed: ``cfg.replace(run={"t_end": 5})``."""
        data = self.model_dump()
        for name, fields in tables.items():
            fields = dict(fields)
            if name == "channel":  # the old names of [convection] fields (epmflow 0.1)
                for old, new in _MOVED_TO_CONVECTION.items():
                    if old in fields:
                        data["convection"][new] = _from_channel_table(old, fields.pop(old))
            data[name].update(fields)
        if not (tables.get("couette_cell") or {}).get("drive"):
            infer_cell_drive(data, tables.get("loading") or {})
        return Config.model_validate(data)


class ConfigError(ValueError):
    """Invalid configuration; the message is one line naming the field."""


CELL_DRIVE_NEEDED = ("couette_cell.drive: unset; give loading.wall_stress (torque control) or "
                     "loading.wall_velocity (rotation-rate control) of the inner cylinder")


def infer_cell_drive(data: dict[str, Any], given_loading: Any, strict: bool = True) -> dict:
    """Set ``data["couette_cell"]["drive"]`` of a couette_cell from the fields the user gave.

    ``given_loading``: the ``[loading]`` fields the user wrote. Exactly one of
    ``wall_stress`` and ``wall_velocity`` among them sets the drive; with ``strict``, both
    or neither raise a one-line :class:`ConfigError` (otherwise the drive stays unset and
    the configuration's check refuses it). Nothing happens for another protocol or when the
    drive is already set.
    """
    loading = data.get("loading")
    cell = data.get("couette_cell")
    if (not isinstance(loading, dict) or loading.get("protocol") != "couette_cell"
            or (cell is not None and not isinstance(cell, dict))
            or (cell or {}).get("drive") is not None):
        return data
    given = [k for k in ("wall_stress", "wall_velocity")
             if isinstance(given_loading, dict) and k in given_loading]
    if len(given) == 1:
        data.setdefault("couette_cell", {})["drive"] = given[0]
    elif strict and given:
        raise ConfigError("loading.wall_stress: a couette_cell is driven by loading.wall_stress "
                          "(torque control) or loading.wall_velocity (rotation-rate control), "
                          "not both; give one (or set couette_cell.drive)")
    elif strict:
        raise ConfigError(CELL_DRIVE_NEEDED)
    return data


def format_validation_error(err: ValidationError) -> str:
    """One line: ``field.path: what is wrong (what is allowed)``."""
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e.get("loc", ()) if p != "__root__")
    msg = e.get("msg", "invalid value")
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    typ = e.get("type", "")
    if typ == "extra_forbidden":
        parent = loc.rsplit(".", 1)[0] if "." in loc else ""
        allowed = _allowed_keys(parent)
        msg = f"unknown key; allowed: {', '.join(allowed)}"
    elif typ in ("model_type", "model_attributes_type", "dict_type"):
        msg = f"must be a table (got {_short(e.get('input'))})"
    elif "input" in e and typ not in ("missing",) and loc and not isinstance(e["input"], dict):
        msg = f"{msg} (got {_short(e['input'])})"  # (a table's own check: not the table)
    if not loc or msg.startswith(loc):
        return msg
    return f"{loc}: {msg}"


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _allowed_keys(table: str) -> list[str]:
    model: type[BaseModel] = Config
    if table:
        model = Config.model_fields[table].annotation  # type: ignore[assignment]
    return list(model.model_fields)


def validate_config(data: dict[str, Any]) -> Config:
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err)) from None


def default_config(name: str = "default") -> Config:
    """An embedded configuration: ``"default"`` (simple shear at the paper's parameters,
    about a minute) or ``"channel"`` (pressure-driven channel flow)."""
    text = resources.files("epmflow").joinpath(f"data/{name}.toml").read_text()
    return validate_config(tomllib.loads(text))


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict[str, Any], overrides: list[str] | None) -> dict[str, Any]:
    """Apply ``table.field=value`` strings (values in TOML syntax; bare words are strings).

    A longer dotted path sets a key of a nested table, as TOML's dotted keys do:
    ``material.rows.sigma_y=[0.5, 1.0]`` is ``[material] rows = { sigma_y = [0.5, 1.0] }``
    (the other keys of ``rows`` are kept).
    """
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected table.field=value")
        key, value = item.split("=", 1)
        parts = [p.strip() for p in key.strip().split(".")]
        if len(parts) < 2 or not all(parts):
            raise ConfigError(f"--set {item!r}: expected table.field=value")
        table, *inner, name = parts
        if table not in Config.model_fields:
            raise ConfigError(f"--set {key}: unknown table; allowed: "
                              f"{', '.join(Config.model_fields)}")
        section = data.setdefault(table, {})
        if not isinstance(section, dict):  # (a file's `lattice = 3`)
            raise ConfigError(f"{table}: must be a table (got {_short(section)})")
        path = table
        for part in inner:  # (nested tables by dotted path: material.rows.sigma_y)
            path = f"{path}.{part}"
            section = section.setdefault(part, {})
            if not isinstance(section, dict):
                raise ConfigError(f"--set {key.strip()}: {path} is not a table (got "
                                  f"{_short(section)})")
        section[name] = _parse_value(value.strip())
    return data


def load_config(path: str | Path | None = None, overrides: list[str] | None = None,
                base: Config | None = None) -> Config:
    """Read a TOML file (``None``: the embedded default) and apply ``--set`` overrides.

    Missing tables and fields take their defaults; a file's fields override ``base`` (the
    embedded default when ``path`` is None, the package defaults otherwise).
    """
    file_data = None
    if path is None:
        data = (base or default_config()).model_dump(exclude_none=True)
        data = {k: dict(v) for k, v in data.items()}
    else:
        try:
            with open(path, "rb") as fh:
                data = file_data = tomllib.load(fh)
        except OSError as err:
            raise ConfigError(f"{path}: cannot read ({err.strerror})") from None
        except UnicodeDecodeError as err:
            raise ConfigError(f"{path}: not UTF-8 text ({err.reason} at byte {err.start}); "
                              "TOML files are UTF-8") from None
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: not valid TOML ({err})") from None
        if base is not None:
            merged = base.model_dump(exclude_none=True)
            for k, v in data.items():
                if isinstance(v, dict) and isinstance(merged.get(k), dict):
                    merged[k].update(v)
                else:
                    merged[k] = v
            data = merged
    given = apply_overrides({}, overrides)  # what the user set: the file, then --set
    for table, fields in (file_data or {}).items():
        given.setdefault(table, {}).update(fields if isinstance(fields, dict) else {})
    data = apply_overrides(data, overrides)
    if not (given.get("couette_cell") or {}).get("drive"):
        infer_cell_drive(data, given.get("loading") or {})
    config = validate_config(data)
    check_protocol_fields(config, given)
    return config


def check_protocol_fields(config: Config, given: dict[str, Any]) -> None:
    """Refuse fields that ``config``'s protocol would ignore.

    ``given`` holds the tables and fields the user wrote (a file's, ``--set``'s); one that
    some protocols own (:attr:`epmflow.protocols.base.Protocol.own_fields`) with a value other
    than its default in a run of another protocol raises a one-line :class:`ConfigError`, as
    does ``loading.wall_stress`` next to ``loading.grad_p`` (which overrides it). Defaults
    never do, so a full dump (``Config.to_toml``, ``epmflow config``) reads back for any
    protocol.
    """
    protocol = config.loading.protocol
    owners: dict[str, list[str]] = {}
    for name, cls in _PROTOCOL_REGISTRY.items():
        for key in cls.own_fields:
            owners.setdefault(key, []).append(name)
    changed = []
    for table, fields in given.items():
        model = getattr(config, table, None)
        if not isinstance(model, BaseModel) or not isinstance(fields, dict):
            continue
        for name in fields:
            info = type(model).model_fields.get(name)
            if info is None or (table == "channel" and name in _MOVED_TO_CONVECTION):
                continue
            if getattr(model, name) != info.get_default(call_default_factory=True):
                changed.append((table, name))
    for table, name in changed:
        users = owners.get(f"{table}.{name}") or owners.get(table)
        if users and protocol not in users:
            raise ConfigError(f"{table}.{name}: only used by protocol {' or '.join(users)} "
                              f"(this run: {protocol})")
    if config.channel.body_force:
        for table, name in changed:
            if table == "loading" and name in ("wall_stress", "grad_p"):
                raise ConfigError(f"loading.{name}: not used when channel.body_force is set "
                                  "(the body force gives the stress profile); set one of them")
    if protocol == "couette_cell":
        unused = ({"wall_stress", "wall_velocity"} - {config.couette_cell.drive}).pop()
        if ("loading", unused) in changed:
            raise ConfigError(f"loading.{unused}: not used when couette_cell.drive = "
                              f"{config.couette_cell.drive} (one drive at a time)")
    if ("loading", "wall_stress") in changed and config.loading.grad_p is not None:
        raise ConfigError("loading.wall_stress: not used when loading.grad_p is set (grad_p "
                          "gives the wall stress |grad_p| * width / 2); set one of them")


# -- the commented configuration (``epmflow config``) --------------------------------------

FIELD_UNITS: dict[str, str] = {
    f"{table}.{name}": field_units(f"{table}.{name}")
    for table, info in Config.model_fields.items()
    for name in info.annotation.model_fields}
"""Units of every field (``table.field``), in model units: stress in sigma_y, time in tau,
length in blocks; ``-`` for switches, names and counts without a unit (each field declares
its own, :func:`field_units`)."""


PROTOCOL_LOADING_FIELDS: dict[str, tuple[str, ...]] = {
    name: tuple(f.partition(".")[2] for f in (*cls.reads, *cls.own_fields)
                if f.startswith("loading."))
    for name, cls in _PROTOCOL_REGISTRY.items()}
"""The ``[loading]`` fields each protocol reads besides ``protocol``."""


def protocol_tables(protocol: str) -> tuple[str, ...]:
    """The tables a run of ``protocol`` reads: lattice, material, loading, run, convection,
    and its own table (``[channel]`` for the wall-bounded ones, ``[oscillatory]``,
    ``[startup]``, ``[relaxation]``)."""
    own = "channel" if _PROTOCOL_REGISTRY[protocol].geometry == "channel" else protocol
    tables = ["lattice", "material", "loading", "run", "convection"]
    extra = [protocol] if protocol != own and protocol in Config.model_fields else []
    return tuple(tables + ([own] if own in Config.model_fields else []) + extra)


def _inline(value: Any) -> str:
    """A value as one line of TOML (inline tables and arrays)."""
    if isinstance(value, dict):
        if not value:
            return "{}"
        return "{ " + ", ".join(f"{k} = {_inline(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_inline(v) for v in value) + "]"
    return tomli_w.dumps({"v": value})[4:].strip()


def _allowed(info) -> str:
    """The allowed values of a field, in words, from its type and constraints."""
    import types
    import typing

    ann = info.annotation
    args = [a for a in typing.get_args(ann) if a is not type(None)] \
        if isinstance(ann, types.UnionType) or typing.get_origin(ann) is typing.Union \
        else [ann]
    words = []
    for a in args:
        if typing.get_origin(a) is Literal:
            words.append(", ".join(f'"{v}"' for v in typing.get_args(a)))
        elif a is bool:
            words.append("true or false")
        elif a is int:
            words.append("an integer")
        elif a is float:
            words.append("a number")
        elif a is str:
            words.append("a string")
        elif typing.get_origin(a) is list:
            inner = typing.get_args(a)[0]
            words.append(f"a list of {'integers' if inner is int else 'numbers'}")
        elif typing.get_origin(a) is dict:
            words.append("a table of lists of numbers")
        else:
            words.append(getattr(a, "__name__", str(a)))
    text = " or ".join(words)
    bounds = []
    for m in info.metadata:
        for attr, sign in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            if getattr(m, attr, None) is not None:
                bound = getattr(m, attr)
                bounds.append(f"{sign} {'2**63' if bound == 2**63 else bound}")
        if getattr(m, "min_length", None):
            bounds.append(f"at least {m.min_length} value(s)")
    return text + (f" {' and '.join(bounds)}" if bounds else "")


def _comment(text: str, indent: str = "") -> list[str]:
    import textwrap

    return [f"# {indent}{line}" for line in textwrap.wrap(text, 92 - len(indent),
                                                         subsequent_indent=indent)] or ["#"]


def commented_toml(config: Config, protocol: str | None = None) -> str:
    """``config`` as TOML with every field's description, units and allowed values as
    comments (``epmflow config``); :func:`load_config` reads it back to ``config``.

    ``protocol``: write only the tables and ``[loading]`` fields that this protocol reads
    (:func:`protocol_tables`, :data:`PROTOCOL_LOADING_FIELDS`), and any other field whose
    value is not its default (so that the file still reads back to ``config``). Fields
    without a value (``None``: TOML has no null) are written as commented-out lines.
    """
    from . import __version__

    lines = [f"# epmflow {__version__} configuration"
             + (f" of protocol {protocol!r}" if protocol else ""),
             "# Model units: stress in sigma_y, time in tau, lengths in blocks (docs/model.md,",
             "# docs/calibration.md for Pa and s). Every field may be omitted (its default,",
             "# from the paper where it gives one); `--set table.field=value` overrides one.",
             "# Each field: its description, then its units, allowed values and default.",
             ""]
    tables = protocol_tables(protocol) if protocol else tuple(Config.model_fields)
    for table in Config.model_fields:
        model = getattr(config, table)
        cls = type(model)
        default = cls()
        keep = []
        for name, info in cls.model_fields.items():
            value, dflt = getattr(model, name), getattr(default, name)
            used = table in tables and (table != "loading" or protocol is None
                                        or name == "protocol"
                                        or name in PROTOCOL_LOADING_FIELDS[protocol])
            if used or value != dflt:
                keep.append((name, info, value, dflt))
        if not keep:
            continue
        doc = " ".join((cls.__doc__ or "").strip().split("\n\n")[0].split())
        lines.append(f"[{table}]")
        lines.extend(_comment(doc.replace("``", "`").removeprefix(f"`[{table}]`: ")))
        lines.append("")
        for name, info, value, dflt in keep:
            unit = FIELD_UNITS.get(f"{table}.{name}", "-")
            desc = info.description or ""
            if table == "loading" and name == "protocol":
                desc = "the loading, one of: " + "; ".join(
                    f"{k} ({v.summary})" for k, v in _PROTOCOL_REGISTRY.items())
            lines.extend(_comment(f"{name}: {desc}"))
            lines.extend(_comment(f"units: {unit}; allowed: {_allowed(info)}; default: "
                                  f"{'unset' if dflt is None else _inline(dflt)}", "  "))
            if value is None:
                lines.append(f"# (unset: write `{name} = VALUE` here to set it)")
            else:
                lines.append(f"{name} = {_inline(value)}")
        lines.append("")
    return "\n".join(lines)
