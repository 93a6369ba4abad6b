"""A sweep: a base configuration, axes of values for config fields, seeds per point.

The TOML file (``epmflow sweep run SWEEP.toml``)::

    base = "channel.toml"         # or a [base] table of configuration tables, or neither
    [axes]
    "loading.wall_stress" = [0.36, 0.48, 0.6]
    "lattice.ly" = [12, 24]
    [sweep]
    seeds = 2                     # runs per point
    mode = "product"              # every combination; "zip": the i-th value of every axis
    output = "runs"               # the sweep's folder, relative to the TOML

Seeds. With ``seed_mode = "spawn"`` (the default) run ``k`` of a point gets the ``k``-th child
of the point's :class:`numpy.random.SeedSequence`, ``SeedSequence(root, spawn_key=(h,))``,
where ``root`` is the base configuration's ``run.seed`` and ``h`` a hash of the point's field
values (SHA-256 of their canonical text). A run's seed thus depends on its point and its
number only: adding points, axes values or seeds later keeps every existing run's seed, and
nothing depends on a process, a worker or a job id. ``seed_mode = "offset"`` gives run ``k``
the seed ``run.seed + k`` at every point (what ``epmflow flowcurve`` always did: its results
stay the same). Every run records its seed (``run.seed`` in its configuration and the
``seed`` attribute of its file); the status file lists them too.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ..config import Config, ConfigError
from ..config import format_validation_error as _config_error

__all__ = ["SweepTable", "Sweep", "RunSpec", "load_sweep", "make_sweep", "field_units"]

_SCALAR = (bool, int, float, str)


class SweepTable(BaseModel):
    """``[sweep]``: how the points are formed, seeded, run and stored."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    seeds: int = Field(1, ge=1, le=10000, description="independent runs per point")
    mode: Literal["product", "zip"] = Field("product", description="product: every "
                                            "combination of the axes' values; zip: the i-th "
                                            "value of every axis (axes of equal length)")
    output: str | None = Field(None, description="the sweep's folder, relative to the TOML "
                                                 "(default: beside it, named after it)")
    seed_mode: Literal["spawn", "offset"] = Field("spawn", description="spawn: SeedSequence "
                                                  "children by point and number; offset: "
                                                  "run.seed + k")
    retries: int = Field(2, ge=0, le=100, description="new attempts for a run that raises")
    checkpoint_interval: float | None = Field(
        None, gt=0, description="simulated time between a run's checkpoints (default: "
                                "run.checkpoint_interval, else t_end / 100): a worker "
                                "that dies loses at most this much of its run, or "
                                "checkpoint_min_seconds of its compute")
    fft_threads: int = Field(1, ge=0, le=64, description="FFT threads of each run where the "
                                                        "base leaves run.fft_threads = 0 "
                                                        "(1: one core per worker process; "
                                                        "0: by lattice size)")
    checkpoint_min_seconds: float = Field(
        60.0, ge=0, description="but not more often than every this many wall seconds "
                                "(run.checkpoint_min_seconds of each run)")
    keep_checkpoints: bool = Field(False, description="keep each run's checkpoint after it "
                                                      "finishes (to extend it with resume)")


def format_validation_error(err: ValidationError) -> str:
    """One line, as for configurations; unknown keys of the sweep file list its own keys."""
    e = err.errors()[0]
    loc = [str(p) for p in e.get("loc", ())]
    if e.get("type") == "extra_forbidden" and (len(loc) == 1 or loc[0] == "sweep"):
        model = SweepTable if len(loc) == 2 else _SweepFile
        return f"{'.'.join(loc)}: unknown key; allowed: {', '.join(model.model_fields)}"
    return _config_error(err)


class _SweepFile(BaseModel):
    model_config = ConfigDict(extra="forbid")

    base: str | dict[str, Any] = Field(default_factory=dict)
    axes: dict[str, list[Any]] = Field(default_factory=dict)
    sweep: SweepTable = Field(default_factory=SweepTable)

    @field_validator("base", mode="before")
    @classmethod
    def _base(cls, value: Any) -> Any:
        if not isinstance(value, str | dict):  # (not the union's report of each member)
            raise ValueError("must be a configuration file's name or a [base] table")
        return value

    @field_validator("axes")
    @classmethod
    def _axes(cls, axes: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in axes.items():
            table, _, name = key.partition(".")
            if table not in Config.model_fields or not name:
                raise ValueError(f"{key!r}: expected table.field with table one of "
                                 f"{', '.join(Config.model_fields)}")
            fields = Config.model_fields[table].annotation.model_fields
            if name not in fields:
                raise ValueError(f"{key!r}: unknown field; allowed: {', '.join(fields)}")
            if table == "run" and name == "seed":
                raise ValueError(f"{key!r}: seeds come from [sweep] seeds and seed_mode")
            if not values:
                raise ValueError(f"{key!r}: needs at least one value")
            if not all(isinstance(v, _SCALAR) for v in values):
                raise ValueError(f"{key!r}: values must be numbers, strings or booleans")
        return axes


def field_units(key: str) -> str:
    """Units of a configuration field (``"loading.shear_rate"`` -> ``"1/tau"``), as the field
    declares them (:func:`epmflow.config.field_units`); ``"1"`` for counts, switches, names
    and dimensionless numbers such as strains, and for a key that is no field."""
    from ..config import field_units as declared

    try:
        units = declared(key)
    except (KeyError, AttributeError):
        return "1"
    unit = units.split(" (")[0]  # "sigma_y (stress)" -> "sigma_y"
    if unit in ("-", "steps", "samples", "runs", "threads", "periods", "orders n",
                "file path", "fraction", "strain", "plastic blocks", "as the scalars",
                "subblocks per edge"):
        return "1"
    return unit.replace(" per block", "/a").replace("blocks", "a")  # (lengths in blocks)


def _value_text(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _hash64(point: dict[str, Any]) -> int:
    text = json.dumps(point, sort_keys=True, separators=(",", ":"))
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little")


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its point, its number among the point's seeds, its files."""

    name: str
    point: dict[str, Any]
    index: tuple[int, ...]      # the point's position on the axes (product) or (i,) (zip)
    seed_index: int
    config: Config
    output: Path | None
    checkpoint: Path | None

    @property
    def seed(self) -> int:
        return int(self.config.run.seed)


class Sweep:
    """A validated sweep: the base configuration, the axes, the runs it makes.

    Build one with :func:`load_sweep` (a TOML file) or :func:`make_sweep` (Python); every
    run's configuration is validated when the sweep is built, before anything runs.
    """

    def __init__(self, base: Config, axes: dict[str, list[Any]], table: SweepTable,
                 folder: Path | None, source: str = ""):
        self.base = base
        self.axes = {k: list(v) for k, v in axes.items()}
        self.table = table
        self.folder = folder
        self.inputs: tuple[Path, ...] = ()  # files the sweep reads (a base file)
        self.source = source
        if table.mode == "zip" and len({len(v) for v in self.axes.values()}) > 1:
            lengths = ", ".join(f"{k} {len(v)}" for k, v in self.axes.items())
            raise ConfigError(f"axes: mode zip needs axes of equal length (got {lengths})")
        if table.mode == "product":
            for key, values in self.axes.items():
                if len({json.dumps(v) for v in values}) != len(values):
                    raise ConfigError(f"axes.{key}: repeated values")
        elif self.axes:
            pts = list(zip(*self.axes.values(), strict=True))
            if len({json.dumps(p) for p in pts}) != len(pts):
                raise ConfigError("axes: mode zip: repeated points")
        short = [k.rpartition(".")[2] for k in self.axes]
        self.dims = {k: (s if short.count(s) == 1 else k) for k, s in zip(self.axes, short,
                                                                         strict=True)}
        self._name_keys = self._name_axes()
        self.runs = self._make_runs()

    # -- points and runs ---------------------------------------------------------------
    def points(self) -> list[tuple[tuple[int, ...], dict[str, Any]]]:
        keys = list(self.axes)
        if not keys:
            return [((), {})]
        if self.table.mode == "zip":
            n = len(self.axes[keys[0]])
            return [((i,), {k: self.axes[k][i] for k in keys}) for i in range(n)]
        ranges = [range(len(self.axes[k])) for k in keys]
        return [(idx, {k: self.axes[k][i] for k, i in zip(keys, idx, strict=True)})
                for idx in itertools.product(*ranges)]

    def run_seed(self, point: dict[str, Any], k: int) -> int:
        root = int(self.base.run.seed)
        if self.table.seed_mode == "offset":
            return root + k
        child = np.random.SeedSequence(root, spawn_key=(_hash64(point), k))
        return int(child.generate_state(1, np.uint64)[0] >> np.uint64(1))  # < 2**63

    def _name_axes(self) -> list[str]:
        """The axes in run names: all of them (product mode, so that a name never changes
        when values are added); in zip mode the first axes that tell the points apart,
        skipping those with one value (a flow curve's runs are named by their rate only)."""
        keys = list(self.axes)
        if self.table.mode == "product" or not keys:
            return keys
        chosen: list[str] = []
        n = len(self.axes[keys[0]])
        for key in keys:
            if len({json.dumps(v) for v in self.axes[key]}) > 1:
                chosen.append(key)
            labels = {json.dumps([self.axes[k][i] for k in chosen]) for i in range(n)}
            if len(labels) == n:
                break
        return chosen

    def run_name(self, point: dict[str, Any], k: int) -> str:
        parts = [f"{self.dims[key]}={_value_text(point[key])}" for key in self._name_keys]
        text = "_".join(parts + [f"seed{k}"])
        return re.sub(r"[^A-Za-z0-9.=+\-_]", "-", text)

    def _config(self, point: dict[str, Any], seed: int) -> Config:
        tables: dict[str, dict[str, Any]] = {}
        for key, value in point.items():
            table, _, name = key.partition(".")
            tables.setdefault(table, {})[name] = value
        run = dict(tables.pop("run", {}))
        base_run = self.base.run
        run.update(seed=seed, progress=False)
        if base_run.fft_threads == 0 and self.table.fft_threads:
            run["fft_threads"] = self.table.fft_threads  # one core per worker (docs/sweeps.md)
        if self.folder is not None:
            t_end = float(run.get("t_end", base_run.t_end))
            run["checkpoint_interval"] = (self.table.checkpoint_interval
                                          or base_run.checkpoint_interval or t_end / 100)
            run["checkpoint_min_seconds"] = self.table.checkpoint_min_seconds
        from ..config import check_protocol_fields

        where = ", ".join(f"{k} = {_value_text(v)}" for k, v in point.items())
        try:
            config = self.base.replace(run=run, **tables)
        except ValidationError as err:
            raise ConfigError(f"point {where or '(base)'}: "
                              f"{_config_error(err)}") from None
        try:  # (an axis the point's protocol would ignore: refused up front)
            check_protocol_fields(config, tables)
        except ConfigError as err:
            raise ConfigError(f"axes: point {where or '(base)'}: {err}") from None
        return config

    def _make_runs(self) -> list[RunSpec]:
        runs = []
        for idx, point in self.points():
            for k in range(self.table.seeds):
                name = self.run_name(point, k)
                out = ck = None
                if self.folder is not None:
                    out = self.folder / f"{name}.nc"
                    ck = self.folder / f"{name}.ckpt.nc"
                runs.append(RunSpec(name, point, idx, k, self._config(point, self.run_seed(
                    point, k)), out, ck))
        return runs

    def describe(self) -> str:
        axes = ", ".join(f"{k} ({len(v)})" for k, v in self.axes.items()) or "no axes"
        return (f"{len(self.runs)} runs: {axes}, {self.table.mode}, {self.table.seeds} "
                f"seed(s) per point")

    def to_toml(self) -> str:
        import tomli_w

        return tomli_w.dumps({"base": self.base.to_dict(), "axes": self.axes,
                              "sweep": self.table.model_dump(exclude_none=True)})


def make_sweep(base: Config, axes: dict[str, list[Any]] | None = None,
               folder: str | Path | None = None, **table: Any) -> Sweep:
    """A sweep from Python: ``make_sweep(cfg, {"loading.shear_rate": [0.01, 0.1]}, "runs",
    seeds=2)``; ``folder=None`` keeps the results in memory (nothing written, nothing to
    resume)."""
    try:
        spec = _SweepFile.model_validate({"axes": axes or {}, "sweep": table})
    except ValidationError as err:
        raise ConfigError(format_validation_error(err)) from None
    return Sweep(base, spec.axes, spec.sweep, None if folder is None else Path(folder))


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep TOML file (one-line :class:`ConfigError` if it is bad)."""
    from ..config import load_config

    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as err:
        raise ConfigError(f"{path}: cannot read ({err.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: not valid TOML ({err})") from None
    try:
        spec = _SweepFile.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err)) from None
    if isinstance(spec.base, str):
        base_path = (path.parent / spec.base)
        base = load_config(base_path)
    else:  # the tables of a configuration file, inline
        from ..config import validate_config

        try:
            base = validate_config(spec.base)
        except ConfigError as err:
            raise ConfigError(f"base.{err}") from None
    folder = path.parent / (spec.sweep.output or path.stem)
    if not isinstance(spec.base, str):
        from ..config import check_protocol_fields

        try:
            check_protocol_fields(base, spec.base)
        except ConfigError as err:
            raise ConfigError(f"base.{err}") from None
    sweep = Sweep(base, spec.axes, spec.sweep, folder.resolve(), source=path.read_text())
    if isinstance(spec.base, str):
        sweep.inputs = (base_path,)
    return sweep

