"""Structured configuration of an experiment: plain dataclasses, one per config group, and `build`.

`pdrjax.study.compose` (and the Hydra entry point ``experiments/run.py``) registers `Config` as the schema,
so an unknown key or a wrong type fails when the config is composed, and hands the tasks a `Config`
instance, never a ``DictConfig``. The groups mirror the library:

- ``sim``: `pdrjax.sim.Scenario` fields (same names); ``sim.sensors.preset`` names a
  `pdrjax.sim.SENSOR_PRESETS` entry and ``sim.sensors.noise_scale`` multiplies its white-noise levels;
  ``sim.route.length_m`` is the length of the stadium lap (`pdrjax.sim.stadium`);
- ``magnetics``: `pdrjax.magnetics.ErrorRanges` fields (the simulated hard/soft-iron errors);
- ``pdr``: the `pdrjax.pdr.PdrParams` tree: ``pdr.steps`` (`StepDetection`), ``pdr.length``
  (``model`` names a `STEP_LENGTH_MODELS` class, the other fields are its parameters), ``pdr.fusion``
  (``rule`` names a `FUSIONS` strategy; α, β, λ are `Eq33`'s; ``tests``, ``filter`` and ``rts`` are
  `Robust`'s: `DisturbanceTests` and `HeadingFilterParams` fields), ``pdr.bias_filter`` (`ResidualBiasFilter`)
  and ``pdr.alignment`` (``gyro_bias`` names a `GYRO_BIAS_SOURCES` entry);
- ``data``: a recorded data set for the real-data tasks (``data.path`` required there);
- ``study``: the task's own settings (walks, seed, grid, precision, figures);
- ``experiment``: which task runs, its name and description.

Every default is read from the library class it feeds, so the library stays the one home of each
default. `build` returns the library objects, whose every parameter is named by its dotted path
(``pdr.fusion.alpha``) in sweeps, fits and results tables (`pdrjax.study.parameter_columns`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import equinox as eqx
import jax.numpy as jnp

from pdrjax.magnetics import ErrorRanges, ResidualBiasFilter, SpherePrior
from pdrjax.params import default_value
from pdrjax.pdr import (
    FUSIONS,
    GYRO_BIAS_SOURCES,
    SCHEMES,
    STEP_LENGTH_MODELS,
    Alignment,
    Calibration,
    DisturbanceTests,
    Eq33,
    HeadingFilterParams,
    PdrParams,
    Power,
    Robust,
    StepDetection,
    StillPhaseVectors,
    WalkingDirection,
)
from pdrjax.pdr.pipeline import PAPER_SCHEMES
from pdrjax.sim import SENSOR_PRESETS, Scenario, stadium

__all__ = [
    "Config",
    "DataConfig",
    "ExperimentConfig",
    "MagneticsConfig",
    "PdrConfig",
    "SimConfig",
    "StudyConfig",
    "build",
    "build_params",
    "build_scenario",
    "flatten_settings",
    "validate",
]

_NOISE_FIELDS = ("acc_noise_density", "gyro_noise_density", "mag_noise_std")


_default = default_value  # the library's default of ``cls.name``, for the schema


def _field_names(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


# ----------------------------------------------------------------------------------------------- sim


@dataclass
class SensorsConfig:
    """The simulated IMU: a `pdrjax.sim.SENSOR_PRESETS` name and a multiplier of its white noise."""

    preset: str = "MPU9250"
    noise_scale: float = 1.0


@dataclass
class RouteConfig:
    """The simulated route: the stadium lap of the paper (`pdrjax.sim.stadium`) of this length."""

    length_m: float = 350.0


@dataclass
class SimConfig:
    """`Scenario` fields (same names), with ``sensors`` and ``route`` as above."""

    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    route: RouteConfig = field(default_factory=RouteConfig)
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
    pose_changes: list[list[float]] = field(default_factory=list)
    pose_change_s: float = _default(Scenario, "pose_change_s")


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


# ----------------------------------------------------------------------------------------------- pdr


@dataclass
class StepsConfig:
    """`StepDetection` fields."""

    threshold_mps2: float = _default(StepDetection, "threshold_mps2")
    min_interval_s: float = _default(StepDetection, "min_interval_s")
    cutoff_hz: float = _default(StepDetection, "cutoff_hz")
    window_s: float = _default(StepDetection, "window_s")
    delay_s: float = _default(StepDetection, "delay_s")
    threshold_mode: str = _default(StepDetection, "threshold_mode")
    slope_width_mps3: float = _default(StepDetection, "slope_width_mps3")
    amplitude_width_mps2: float = _default(StepDetection, "amplitude_width_mps2")
    interval_width_s: float = _default(StepDetection, "interval_width_s")


@dataclass
class LengthConfig:
    """``model``: a `STEP_LENGTH_MODELS` name; ``tau`` (every model's) and ``exponent`` (`Power`'s)."""

    model: str = Power.name
    tau: float = _default(Power, "tau")
    exponent: float = _default(Power, "exponent")


def _fields_of(cls) -> dict:
    return {name: _default(cls, name) for name in cls.__dataclass_fields__}


DisturbanceTestsConfig = dataclasses.make_dataclass(
    "DisturbanceTestsConfig", [(name, float, value) for name, value in _fields_of(DisturbanceTests).items()]
)
DisturbanceTestsConfig.__doc__ = "`pdrjax.pdr.DisturbanceTests` fields (the robust fusion's detector)."
HeadingFilterConfig = dataclasses.make_dataclass(
    "HeadingFilterConfig", [(name, float, value) for name, value in _fields_of(HeadingFilterParams).items()]
)
HeadingFilterConfig.__doc__ = "`pdrjax.pdr.HeadingFilterParams` fields (the robust fusion's filter)."


@dataclass
class FusionConfig:
    """``rule``: a `FUSIONS` name (``eq33``, the paper's, or ``robust``); α, β, λ, the gate width and the
    gate's reading (``magnitude`` or ``as_written``) are `Eq33`'s; ``tests`` (the detector's thresholds,
    `DisturbanceTests`), ``filter`` (the heading filter's noise levels, `HeadingFilterParams`) and
    ``rts`` (the forward-backward heading smoother) are `Robust`'s."""

    rule: str = Eq33.name
    alpha: float = _default(Eq33, "alpha")
    beta: float = _default(Eq33, "beta")
    lam: float = _default(Eq33, "lam")
    angle_width_rad: float = _default(Eq33, "angle_width_rad")
    gate: str = _default(Eq33, "gate")
    tests: DisturbanceTestsConfig = field(default_factory=DisturbanceTestsConfig)
    filter: HeadingFilterConfig = field(default_factory=HeadingFilterConfig)
    rts: bool = False


@dataclass
class BiasFilterConfig:
    """`ResidualBiasFilter` fields."""

    process_std_uT: float = _default(ResidualBiasFilter, "process_std_uT")
    measurement_std_uT: float = _default(ResidualBiasFilter, "measurement_std_uT")
    initial_std_uT: float = _default(ResidualBiasFilter, "initial_std_uT")
    gate_probability: float = _default(ResidualBiasFilter, "gate_probability")
    redraw: bool = _default(ResidualBiasFilter, "redraw")
    noise_rate_hz: float | None = None


@dataclass
class AlignmentConfig:
    """`Alignment` fields; ``gyro_bias`` names a `GYRO_BIAS_SOURCES` entry (``still``, ``none`` or
    ``still_vectors``); ``bias_window_s`` and ``bias_endpoint_s`` are `StillPhaseVectors`' window and
    end-point averaging (ignored by the other sources).
    ``declination_rad`` None: in simulation the simulated site's (`Scenario.field_declination_rad`), as a
    user would enter the local value; on recordings 0 (a data set's preset gives its site's)."""

    gyro_bias: str = "still"
    tilt_gain: float = _default(Alignment, "tilt_gain")
    bias_gain: float = _default(Alignment, "bias_gain")
    declination_rad: float | None = None
    fallback_s: float = _default(Alignment, "fallback_s")
    bias_window_s: float = _default(StillPhaseVectors, "window_s")
    bias_endpoint_s: float = _default(StillPhaseVectors, "endpoint_s")


CALIBRATION_PRIORS = ("none", "sphere")
"""``pdr.calibration.prior``: the paper's plain fit, or a `SpherePrior`."""


@dataclass
class CalibrationConfig:
    """`Calibration`: ``prior`` is ``none`` (the paper's least-squares ellipsoid) or ``sphere`` (a
    `SpherePrior` with these standard deviations; its field is the data's sphere radius)."""

    prior: str = "none"
    shape_std: float = _default(SpherePrior, "shape_std")
    field_log_std: float = _default(SpherePrior, "field_log_std")


@dataclass
class WalkingDirectionConfig:
    """`WalkingDirection` fields: ``enabled`` (the phone preset's walking-direction correction of the
    heading), ``mode`` (``pose_changes``, ``continuous`` or ``trailing``) and its detection settings."""

    enabled: bool = _default(WalkingDirection, "enabled")
    mode: str = _default(WalkingDirection, "mode")
    window_steps: int = _default(WalkingDirection, "window_steps")
    persist_steps: int = _default(WalkingDirection, "persist_steps")
    threshold_rad: float = _default(WalkingDirection, "threshold_rad")
    max_turn_rad: float = _default(WalkingDirection, "max_turn_rad")
    max_step_gap_s: float = _default(WalkingDirection, "max_step_gap_s")
    half_window_s: float = _default(WalkingDirection, "half_window_s")
    lag_s: float = _default(WalkingDirection, "lag_s")


@dataclass
class PdrConfig:
    """The `PdrParams` tree (see the module docstring)."""

    steps: StepsConfig = field(default_factory=StepsConfig)
    length: LengthConfig = field(default_factory=LengthConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    bias_filter: BiasFilterConfig = field(default_factory=BiasFilterConfig)
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    walking_direction: WalkingDirectionConfig = field(default_factory=WalkingDirectionConfig)


# --------------------------------------------------------------------------------------- data, study


DATA_KINDS = ("none", "ipin", "ipol", "tyrex", "broad", "csv")
"""``data.kind``: the loader of the recorded data set a task reads (none: simulated walks only)."""


@dataclass
class DataConfig:
    """A recorded data set: its loader's ``kind`` (ipin, tyrex, ipol, broad, csv), the ``path`` to it
    (required by the tasks that read one) and the common clock rate ``fs`` (Hz; null: the loader's)."""

    kind: str = "none"
    path: str | None = None
    fs: float | None = None
    calibration_path: str | None = None


@dataclass
class StudyConfig:
    """Settings of the task: ``num_walks``/``seed``/``chunk_size``/``schemes``/``grid``/``points`` (`monte_carlo`;
    ``points``: named parameter points instead of a grid, e.g. an ablation),
    ``precision`` (float32 or float64, applied by the entry point), ``figures``, ``figure_walk`` (the
    walk drawn in the calibration and trajectory figures), ``distort_seed`` (ipin_eval: add a known
    magnetometer error), ``fit_names`` and ``fit_max_steps`` (fit: `PdrParams` paths and
    Levenberg–Marquardt iterations; ipin_eval: ``fit_json``, a fit's values to start from), ``sync`` and ``warmup_s`` (tyrex_heading: the capture time
    alignment scored, ``file`` or ``gyro``, and the seconds not scored after the first sample),
    ``rts_lag_s`` (tyrex_heading: adds the fixed-lag smoother's rows with that lag, s),
    ``truth_deg`` and ``phone_gyro`` (disturbance_mc: the field turn that counts as disturbed, and a
    phone's gyro trusted as delivered instead of the still-phase bias removal; the detector's settings,
    its debounce included, are ``pdr.fusion.tests``)."""

    num_walks: int = 50
    seed: int = 0
    chunk_size: int = 10
    schemes: list[str] = field(default_factory=lambda: list(PAPER_SCHEMES))
    grid: dict[str, list[float]] = field(default_factory=dict)
    points: dict[str, dict[str, float]] = field(default_factory=dict)
    precision: str = "float32"
    figures: bool = True
    figure_walk: int = 0
    distort_seed: int | None = None
    fit_names: list[str] = field(
        default_factory=lambda: ["length.tau", "fusion.alpha", "fusion.beta", "fusion.lam"]
    )
    fit_max_steps: int = 20
    fit_json: str | None = None
    sync: str = "file"
    warmup_s: float = 5.0
    rts_lag_s: float | None = None
    truth_deg: float = 3.0
    phone_gyro: bool = False


@dataclass
class ExperimentConfig:
    """``task``: a `pdrjax.study.TASKS` name; ``name`` (the output folder) and ``description``."""

    task: str = "monte_carlo"
    name: str = "paper"
    description: str = "The paper's table 1: three schemes on the 350 m lap."


@dataclass
class Config:
    sim: SimConfig = field(default_factory=SimConfig)
    magnetics: MagneticsConfig = field(default_factory=MagneticsConfig)
    pdr: PdrConfig = field(default_factory=PdrConfig)
    data: DataConfig = field(default_factory=DataConfig)
    study: StudyConfig = field(default_factory=StudyConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)


# ----------------------------------------------------------------------------------- build, validate


def _check(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(f"config: {message}")


def _one_of(value: str, choices, name: str) -> None:
    _check(value in choices, f"{name} must be one of {sorted(choices)}, got {value!r}")


def validate(config: Config) -> None:
    """Clear errors for impossible values before any work (the schema rejects unknown keys and wrong
    types; the library Modules check their own values when `build` makes them)."""
    sim, study = config.sim, config.study
    _one_of(config.data.kind, DATA_KINDS, "data.kind")
    _one_of(sim.sensors.preset, SENSOR_PRESETS, "sim.sensors.preset")
    _check(
        sim.sensors.noise_scale >= 0, f"sim.sensors.noise_scale must be ≥ 0, got {sim.sensors.noise_scale}"
    )
    _check(sim.route.length_m > 0, f"sim.route.length_m must be positive, got {sim.route.length_m}")
    _check(sim.fs > 0, f"sim.fs must be positive, got {sim.fs}")
    for name in ("calibration_s", "still_s", "walk_s"):
        _check(getattr(sim, name) > 0, f"sim.{name} must be positive, got {getattr(sim, name)}")
    for name in ("walk_offset_uT", "drift_std_uT", "disturbance_scale"):
        _check(getattr(sim, name) >= 0, f"sim.{name} must be ≥ 0, got {getattr(sim, name)}")
    _check(sim.drift_tau_s > 0, f"sim.drift_tau_s must be positive, got {sim.drift_tau_s}")
    _check(study.num_walks >= 1, f"study.num_walks must be ≥ 1, got {study.num_walks}")
    _check(study.chunk_size >= 1, f"study.chunk_size must be ≥ 1, got {study.chunk_size}")
    _check(not (study.grid and study.points), "study.grid and study.points exclude each other; give one")
    _one_of(study.precision, ("float32", "float64"), "study.precision")
    unknown = [s for s in study.schemes if s not in SCHEMES]
    _check(
        bool(study.schemes) and not unknown,
        f"study.schemes must be a non-empty subset of {SCHEMES}, got {list(study.schemes)}",
    )
    _check(
        0 <= study.figure_walk < study.num_walks,
        f"study.figure_walk must lie in [0, num_walks), got {study.figure_walk}",
    )
    pdr = config.pdr
    _one_of(pdr.length.model, STEP_LENGTH_MODELS, "pdr.length.model")
    _one_of(pdr.fusion.rule, FUSIONS, "pdr.fusion.rule")
    # Robust's own settings (the smoother, the detector, the filter) given with another rule.
    robust_only = ["pdr.fusion.rts"] if pdr.fusion.rts else []
    for group, defaults in (("tests", DisturbanceTestsConfig()), ("filter", HeadingFilterConfig())):
        robust_only += [
            f"pdr.fusion.{group}.{name}"
            for name, value in dataclasses.asdict(getattr(pdr.fusion, group)).items()
            if value != getattr(defaults, name)
        ]
    _check(
        not robust_only or pdr.fusion.rule == Robust.name,
        f"{', '.join(robust_only)} set the robust heading filter's smoother, detector or noise levels: "
        f"set pdr.fusion.rule={Robust.name} (got rule={pdr.fusion.rule})",
    )
    _one_of(pdr.alignment.gyro_bias, GYRO_BIAS_SOURCES, "pdr.alignment.gyro_bias")
    _one_of(pdr.calibration.prior, CALIBRATION_PRIORS, "pdr.calibration.prior")


def build_params(pdr: PdrConfig, *, default_declination_rad: float = 0.0) -> PdrParams:
    """The `PdrParams` a ``pdr`` config group describes (each Module checks its values: a ValueError
    names the class and the field, e.g. ``Eq33: alpha must be ≥ 0``)."""
    length_cls = STEP_LENGTH_MODELS[pdr.length.model]
    length_fields = {
        k: v for k, v in dataclasses.asdict(pdr.length).items() if k in length_cls.__dataclass_fields__
    }
    fusion_cls = FUSIONS[pdr.fusion.rule]
    fusion_fields = {
        k: v for k, v in dataclasses.asdict(pdr.fusion).items() if k in fusion_cls.__dataclass_fields__
    }
    if fusion_cls is Robust:
        fusion_fields["tests"] = DisturbanceTests(**fusion_fields["tests"])
        fusion_fields["filter"] = HeadingFilterParams(**fusion_fields["filter"])
    alignment = dataclasses.asdict(pdr.alignment)
    declination = alignment.pop("declination_rad")
    source = GYRO_BIAS_SOURCES[alignment.pop("gyro_bias")]
    source_fields = {
        "window_s": alignment.pop("bias_window_s"),
        "endpoint_s": alignment.pop("bias_endpoint_s"),
    }
    gyro_bias = source(**{k: v for k, v in source_fields.items() if k in source.__dataclass_fields__})
    calibration = pdr.calibration
    _one_of(calibration.prior, CALIBRATION_PRIORS, "pdr.calibration.prior")
    prior = None
    if calibration.prior == "sphere":
        prior = SpherePrior(shape_std=calibration.shape_std, field_log_std=calibration.field_log_std)
    return PdrParams(
        steps=StepDetection(**dataclasses.asdict(pdr.steps)),
        length=length_cls(**length_fields),
        fusion=fusion_cls(**fusion_fields),
        bias_filter=ResidualBiasFilter(**dataclasses.asdict(pdr.bias_filter)),
        alignment=Alignment(
            gyro_bias=gyro_bias,
            declination_rad=default_declination_rad if declination is None else declination,
            **alignment,
        ),
        calibration=Calibration(prior=prior),
        walking_direction=WalkingDirection(**dataclasses.asdict(pdr.walking_direction)),
    )


def build_scenario(config: Config) -> Scenario:
    """The `Scenario` the ``sim`` and ``magnetics`` groups describe."""
    sim = config.sim
    sensors = SENSOR_PRESETS[sim.sensors.preset]
    for name in _NOISE_FIELDS:
        sensors = eqx.tree_at(
            lambda s, n=name: getattr(s, n),
            sensors,
            jnp.asarray(getattr(sensors, name)) * sim.sensors.noise_scale,
        )
    fields = {
        f.name: getattr(sim, f.name) for f in dataclasses.fields(sim) if f.name not in ("sensors", "route")
    }
    fields["max_steps"] = int(fields["max_steps"])
    fields["calibration_orientations"] = int(fields["calibration_orientations"])
    fields["pose_changes"] = jnp.asarray(fields["pose_changes"], jnp.zeros(()).dtype)  # [] is no change
    return Scenario(
        route=stadium(sim.route.length_m),
        sensors=sensors,
        error_ranges=ErrorRanges(**dataclasses.asdict(config.magnetics)),
        **fields,
    )


def build(config: Config) -> tuple[Scenario, PdrParams]:
    """The `Scenario` and `PdrParams` a validated `Config` describes."""
    validate(config)
    scenario = build_scenario(config)
    params = build_params(config.pdr, default_declination_rad=float(scenario.field_declination_rad))
    return scenario, params


def flatten_settings(config: Config) -> dict[str, object]:
    """The task settings (``study.*``, ``experiment.*``, ``data.*``) as one flat row (lists and dicts as
    strings): what a results table records besides the parameters."""
    flat = {}
    for group in ("study", "experiment", "data"):
        for name, value in dataclasses.asdict(getattr(config, group)).items():
            flat[f"{group}.{name}"] = value if isinstance(value, int | float | str | bool) else repr(value)
    return flat
