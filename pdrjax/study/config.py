"""Structured configuration of an experiment: plain dataclasses, one per config group, and `build`.

The Hydra entry points in ``experiments/`` register these as schemas (so a typo fails when the config is
composed) and hand `run_experiment` a `Config` instance, never a ``DictConfig``. Field names equal the
keyword arguments they feed (`pdrjax.sim.Scenario`, `pdrjax.magnetics.ErrorRanges`,
`pdrjax.pdr.PdrParams`, `pdrjax.study.monte_carlo`); defaults are read from those classes, so the
library stays the one home of every default. Exceptions, documented on the fields: the sensor preset
name, a noise multiplier and the route length.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import equinox as eqx
import jax.numpy as jnp

from pdrjax.magnetics import ErrorRanges
from pdrjax.pdr import FUSIONS, SCHEMES, PdrParams
from pdrjax.sim import BMI160, IDEAL, MPU9250, Scenario, stadium

__all__ = [
    "SENSOR_PRESETS",
    "Config",
    "ExperimentConfig",
    "FilterConfig",
    "MagneticsConfig",
    "PdrConfig",
    "SimConfig",
    "StudyConfig",
    "build",
]

SENSOR_PRESETS = {"MPU9250": MPU9250, "BMI160": BMI160, "IDEAL": IDEAL}
_NOISE_FIELDS = ("acc_noise_density", "gyro_noise_density", "mag_noise_std")


def _default(cls, name: str):
    """The library's default of ``cls.name`` (floats as Python floats, for the schema)."""
    spec = cls.__dataclass_fields__[name]
    value = spec.default if spec.default is not dataclasses.MISSING else spec.default_factory()
    return value if isinstance(value, bool | int | str) else float(value)


@dataclass
class SimConfig:
    """`Scenario` fields (same names), plus ``sensors`` (a preset: MPU9250, BMI160, IDEAL), ``noise_scale``
    (multiplies the preset's white-noise levels) and ``route_length_m`` (of the default stadium lap)."""

    sensors: str = "MPU9250"
    noise_scale: float = 1.0
    route_length_m: float = 350.0
    fs: float = _default(Scenario, "fs")
    calibration_s: float = _default(Scenario, "calibration_s")
    still_s: float = _default(Scenario, "still_s")
    walk_s: float = _default(Scenario, "walk_s")
    max_steps: int = _default(Scenario, "max_steps")
    calibration_tilt_rad: float = _default(Scenario, "calibration_tilt_rad")
    calibration_orientations: int = _default(Scenario, "calibration_orientations")
    walk_offset_uT: float = _default(Scenario, "walk_offset_uT")
    drift_std_uT: float = _default(Scenario, "drift_std_uT")
    drift_tau_s: float = _default(Scenario, "drift_tau_s")
    disturbance_scale: float = _default(Scenario, "disturbance_scale")


def _ranges_default(name: str):
    """The default scenario's error range ``name`` (`pdrjax.sim.MIMU_ERROR_RANGES`)."""
    return float(getattr(Scenario().error_ranges, name))


@dataclass
class MagneticsConfig:
    """`ErrorRanges` fields: the ranges the random hard/soft-iron errors are drawn from (defaults: the
    default scenario's, `pdrjax.sim.MIMU_ERROR_RANGES`)."""

    scale_factor: float = _ranges_default("scale_factor")
    non_orthogonality_rad: float = _ranges_default("non_orthogonality_rad")
    soft_iron_diagonal: float = _ranges_default("soft_iron_diagonal")
    soft_iron_coupling: float = _ranges_default("soft_iron_coupling")
    hard_iron_min_uT: float = _ranges_default("hard_iron_min_uT")
    hard_iron_max_uT: float = _ranges_default("hard_iron_max_uT")
    sensor_bias_uT: float = _ranges_default("sensor_bias_uT")


@dataclass
class FilterConfig:
    """The residual-bias UKF's noise levels (`PdrParams` fields of the same names)."""

    bias_process_std_uT: float = _default(PdrParams, "bias_process_std_uT")
    bias_measurement_std_uT: float = _default(PdrParams, "bias_measurement_std_uT")


@dataclass
class PdrConfig:
    """`PdrParams` fields other than the filter's."""

    tau: float = _default(PdrParams, "tau")
    exponent: float = _default(PdrParams, "exponent")
    alpha: float = _default(PdrParams, "alpha")
    beta: float = _default(PdrParams, "beta")
    lam: float = _default(PdrParams, "lam")
    threshold_mps2: float = _default(PdrParams, "threshold_mps2")
    min_interval_s: float = _default(PdrParams, "min_interval_s")
    # None: the simulated site's declination (`Scenario.field_declination_rad`), as a user would enter
    # the local value; a number overrides it.
    declination_rad: float | None = None
    tilt_gain: float = _default(PdrParams, "tilt_gain")


@dataclass
class StudyConfig:
    """`monte_carlo` arguments, plus ``precision`` (float32 or float64), ``figures`` and ``figure_walk``
    (the walk drawn in the calibration and trajectory figures)."""

    num_walks: int = 50
    seed: int = 0
    chunk_size: int = 10
    schemes: list[str] = field(default_factory=lambda: ["uncalibrated", "initial", "online"])
    # "eq33" (the paper's fusion) or "robust" (pdrjax.pdr.robust_heading's filter); see pdrjax.pdr.run.
    fusion: str = "eq33"
    grid: dict[str, list[float]] = field(default_factory=dict)
    precision: str = "float32"
    figures: bool = True
    figure_walk: int = 0


@dataclass
class ExperimentConfig:
    name: str = "paper"
    description: str = "The paper's table 1: three schemes on the 350 m lap."


@dataclass
class Config:
    sim: SimConfig = field(default_factory=SimConfig)
    magnetics: MagneticsConfig = field(default_factory=MagneticsConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    pdr: PdrConfig = field(default_factory=PdrConfig)
    study: StudyConfig = field(default_factory=StudyConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(f"config: {message}")


def validate(config: Config) -> None:
    """Clear errors for impossible values (the schema already rejects unknown keys and wrong types)."""
    sim, study, pdr, flt = config.sim, config.study, config.pdr, config.filter
    _check(
        sim.sensors in SENSOR_PRESETS,
        f"sim.sensors must be one of {sorted(SENSOR_PRESETS)}, got {sim.sensors!r}",
    )
    _check(sim.noise_scale >= 0, f"sim.noise_scale must be ≥ 0, got {sim.noise_scale}")
    _check(sim.route_length_m > 0, f"sim.route_length_m must be positive, got {sim.route_length_m}")
    _check(sim.fs > 0, f"sim.fs must be positive, got {sim.fs}")
    for name in ("calibration_s", "still_s", "walk_s"):
        _check(getattr(sim, name) > 0, f"sim.{name} must be positive, got {getattr(sim, name)}")
    for name in ("walk_offset_uT", "drift_std_uT", "disturbance_scale"):
        _check(getattr(sim, name) >= 0, f"sim.{name} must be ≥ 0, got {getattr(sim, name)}")
    _check(sim.drift_tau_s > 0, f"sim.drift_tau_s must be positive, got {sim.drift_tau_s}")
    _check(study.num_walks >= 1, f"study.num_walks must be ≥ 1, got {study.num_walks}")
    _check(study.chunk_size >= 1, f"study.chunk_size must be ≥ 1, got {study.chunk_size}")
    _check(
        study.precision in ("float32", "float64"),
        f"study.precision must be float32 or float64, got {study.precision!r}",
    )
    unknown = [s for s in study.schemes if s not in SCHEMES]
    _check(
        bool(study.schemes) and not unknown,
        f"study.schemes must be a non-empty subset of {SCHEMES}, got {list(study.schemes)}",
    )
    _check(study.fusion in FUSIONS, f"study.fusion must be one of {FUSIONS}, got {study.fusion!r}")
    _check(
        0 <= study.figure_walk < study.num_walks,
        f"study.figure_walk must lie in [0, num_walks), got {study.figure_walk}",
    )
    _check(pdr.tau > 0, f"pdr.tau must be positive, got {pdr.tau}")
    _check(
        pdr.alpha >= 0 and pdr.beta >= 0 and pdr.alpha + pdr.beta > 0,
        f"pdr.alpha and pdr.beta must be ≥ 0 and not both 0, got {pdr.alpha}, {pdr.beta}",
    )
    _check(pdr.lam >= 0, f"pdr.lam must be ≥ 0, got {pdr.lam}")
    _check(pdr.min_interval_s >= 0, f"pdr.min_interval_s must be ≥ 0, got {pdr.min_interval_s}")
    _check(pdr.tilt_gain >= 0, f"pdr.tilt_gain must be ≥ 0, got {pdr.tilt_gain}")
    _check(
        flt.bias_process_std_uT > 0 and flt.bias_measurement_std_uT > 0,
        "filter noise levels must be positive",
    )


def build(config: Config) -> tuple[Scenario, PdrParams]:
    """The `Scenario` and `PdrParams` a validated `Config` describes."""
    validate(config)
    sim = config.sim
    sensors = SENSOR_PRESETS[sim.sensors]
    for name in _NOISE_FIELDS:
        sensors = eqx.tree_at(
            lambda s, n=name: getattr(s, n), sensors, jnp.asarray(getattr(sensors, name)) * sim.noise_scale
        )
    ranges = ErrorRanges(**dataclasses.asdict(config.magnetics))
    scenario_fields = {
        f.name: getattr(sim, f.name)
        for f in dataclasses.fields(sim)
        if f.name not in ("sensors", "noise_scale", "route_length_m")
    }
    scenario_fields["max_steps"] = int(scenario_fields["max_steps"])
    scenario_fields["calibration_orientations"] = int(scenario_fields["calibration_orientations"])
    scenario = Scenario(
        route=stadium(sim.route_length_m), sensors=sensors, error_ranges=ranges, **scenario_fields
    )
    pdr = dataclasses.asdict(config.pdr)
    if pdr["declination_rad"] is None:
        pdr["declination_rad"] = float(scenario.field_declination_rad)
    params = PdrParams(**pdr, **dataclasses.asdict(config.filter))
    return scenario, params


def flatten(config: Config) -> dict[str, object]:
    """``{"config.sim.walk_s": 340.0, ...}``: the config as one flat row (lists and dicts as strings)."""
    flat = {}
    for group in dataclasses.fields(config):
        for name, value in dataclasses.asdict(getattr(config, group.name)).items():
            flat[f"config.{group.name}.{name}"] = (
                value if isinstance(value, int | float | str | bool) else repr(value)
            )
    return flat
