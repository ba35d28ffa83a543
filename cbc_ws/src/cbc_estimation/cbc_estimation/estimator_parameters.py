"""estimator_node's parameters, in one table, and what they make: the PLKF, its IMM modes and
the tracker's settings.

estimator_node declares the table's parameters and builds its tracker with
`estimator_settings`; `cbc plkf replay` and `cbc plkf fit-noise` build the same settings from
a parameters file.  One table serves both, so that a replayed run uses what the node would.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from cbc_sim.errors import ConfigError, require_range

from .imm import DEFAULT_MODES, IMMParams
from .plkf import PLKFParams
from .tracks import DEFAULT_GATE_PROBABILITY

MOTION_MODELS = ("plkf", "imm")
# Declared by the runtime, not by the estimator (cbc_sim.node_runtime, rclpy).
RUNTIME_PARAMETERS = ("use_sim_time", "stats_period_s")


@dataclass(frozen=True)
class Parameter:
    """One declared parameter.  default: its value, or a function of the values declared before
    it (merge_distance_m defaults to diameter_m); lo, hi: the range of a number."""
    name: str
    default: object
    description: str
    lo: float | None = None
    hi: float | None = None

    def default_given(self, earlier: dict) -> object:
        return self.default(earlier) if callable(self.default) else self.default


_PLKF = PLKFParams()
ESTIMATOR_PARAMETERS: tuple[Parameter, ...] = (
    Parameter("sigma_p2", _PLKF.sigma_p2, "position process noise density, m^2/s", 0.0),
    Parameter("sigma_v2", _PLKF.sigma_v2, "velocity process noise density, m^2/s^3", 0.0),
    Parameter("sigma_mu2", _PLKF.sigma_mu2, "bearing noise variance, rad^2", 0.0),
    Parameter("sigma_omega2", _PLKF.sigma_omega2, "field-angle noise variance, rad^2", 0.0),
    Parameter("diameter_m", _PLKF.diameter_m, "physical diameter of a neighbour, m", 0.0),
    Parameter("sigma_v0", _PLKF.sigma_v0, "initial velocity std of a new track, m/s", 0.0),
    Parameter("sigma_yaw2", _PLKF.sigma_yaw2, "odometry yaw-rate error density, rad^2/s (0: exact; the IMM needs "
              "it when odometry can arrive a frame late)", 0.0),
    Parameter("sigma_el2", _PLKF.sigma_el2, "vertical (elevation) bearing noise variance, rad^2 (0: sigma_mu2, "
              "the paper's isotropic R)", 0.0),
    Parameter("bias_sigma_mu2", _PLKF.bias_sigma_mu2, "variance of the bearing errors' slowly varying part, rad^2 "
              "(all bias_sigma_* 0: no bias states, the paper's filter; cbc_estimation.plkf)", 0.0),
    Parameter("bias_sigma_el2", _PLKF.bias_sigma_el2, "the same for the elevation, rad^2 (0: bias_sigma_mu2)", 0.0),
    Parameter("bias_sigma_omega2", _PLKF.bias_sigma_omega2, "the same for the field angle, rad^2", 0.0),
    Parameter("bias_time_s", _PLKF.bias_time_s, "correlation time of the measurement bias (Gauss-Markov), s", 0.0),
    Parameter("bias_consider", _PLKF.bias_consider, "true: the bias states are consider states (Schmidt-Kalman: "
              "their covariance is carried, their estimate stays 0)"),
    Parameter("track_timeout_s", 1.0, "delete a track not measured for this long, s", 0.0),
    Parameter("gate_probability", DEFAULT_GATE_PROBABILITY, "chi-square(3) gate of the association", 0.5, 0.99999),
    Parameter("min_hits", 3, "publish a track once it has this many measurements (a false detection seldom "
              "repeats)", 1, 1000),
    Parameter("merge_distance_m", lambda earlier: earlier["diameter_m"], "tracks closer than this follow one robot "
              "and are merged, m (default: diameter_m; 0 = never)", 0.0, 5.0),
    Parameter("capture_stamps", True, "take each detection at its own header stamp, its camera frame's capture "
              "time (free-running cameras): its bearing turned by the robot's rotation since, the neighbour where "
              "the relative motion had it then; false: every detection is taken at its frame's stamp"),
    Parameter("frame_id", "", "frame of the output; empty = the detections' frame"),
    Parameter("motion_model", "plkf", "plkf: one PLKF per track with sigma_p2, sigma_v2 (the paper's); imm: an IMM "
              "of PLKFs, one per (imm_sigma_p2, imm_sigma_v2) motion mode"),
    Parameter("imm_sigma_p2", [m.sigma_p2 for m in DEFAULT_MODES],
              "imm: position process noise density of each motion mode, m^2/s"),
    Parameter("imm_sigma_v2", [m.sigma_v2 for m in DEFAULT_MODES],
              "imm: velocity process noise density of each motion mode, m^2/s^3"),
    Parameter("imm_switch_rate_hz", IMMParams().switch_rate_hz, "imm: rate at which a neighbour leaves its motion "
              "mode, 1/s", 0.0),
)
_BY_NAME = {p.name: p for p in ESTIMATOR_PARAMETERS}
_PLKF_TYPES = {f.name: f.type for f in fields(PLKFParams)}


@dataclass
class EstimatorSettings:
    """What estimator_node runs with: the PLKF, its IMM modes (None: one PLKF per track), the
    tracker's settings (Tracker's keyword arguments), the publishing threshold min_hits, the
    output frame, and the given parameters that are not the estimator's."""
    params: PLKFParams
    imm: IMMParams | None
    tracker_options: dict
    min_hits: int
    frame_id: str
    motion_model: str
    ignored: list


def complete(values: dict) -> dict:
    """Every estimator parameter: the given value, else its default (as the node declares it)."""
    out = {}
    for p in ESTIMATOR_PARAMETERS:
        out[p.name] = values[p.name] if p.name in values else p.default_given(out)
    return out


def number(name: str, value, where: str | None = None) -> float:
    """value as a float.  A string that reads as one counts: YAML 1.1 (PyYAML) reads an unquoted
    1e-06 as a string, ROS 2's parameter parser as a double."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(_named(name, where), value, "a number")
    return float(value)


def estimator_settings(values: dict, where: str | None = None) -> EstimatorSettings:
    """EstimatorSettings from estimator parameter values (missing ones take the node's
    defaults); where names their source in errors: ConfigError's parameter is "WHERE: NAME"."""
    try:
        return _settings(values, where)
    except ConfigError as exc:
        if where is None or exc.parameter.startswith(f"{where}: "):
            raise
        raise ConfigError(_named(exc.parameter, where), exc.value, exc.expected) from None


def _named(name: str, where: str | None) -> str:
    return name if where is None else f"{where}: {name}"


def _settings(given: dict, where: str | None) -> EstimatorSettings:
    values = complete(given)
    plkf = {}
    for name, kind in _PLKF_TYPES.items():
        value = values[name]
        if kind in (bool, "bool"):
            if not isinstance(value, bool):
                raise ConfigError(_named(name, where), value, "true or false")
            plkf[name] = value
        else:
            plkf[name] = number(name, value, where)
    params = PLKFParams(**plkf).validate()
    for name in ("track_timeout_s", "gate_probability", "merge_distance_m", "imm_switch_rate_hz"):
        values[name] = number(name, values[name], where)
        _require_in_range(_BY_NAME[name], values[name], where)
    min_hits = values["min_hits"]
    if isinstance(min_hits, bool) or not isinstance(min_hits, int):
        raise ConfigError(_named("min_hits", where), min_hits, "a whole number of measurements")
    _require_in_range(_BY_NAME["min_hits"], min_hits, where)
    model = values["motion_model"]
    if model not in MOTION_MODELS:
        raise ConfigError(_named("motion_model", where), model, " | ".join(MOTION_MODELS))
    imm = (IMMParams.from_lists(values["imm_sigma_p2"], values["imm_sigma_v2"], values["imm_switch_rate_hz"])
           if model == "imm" else None)
    if not isinstance(values["capture_stamps"], bool):
        raise ConfigError(_named("capture_stamps", where), values["capture_stamps"], "true or false")
    tracker = {"timeout_s": values["track_timeout_s"], "gate_probability": values["gate_probability"],
               "merge_distance_m": values["merge_distance_m"], "capture_stamps": values["capture_stamps"]}
    ignored = sorted(set(given) - set(_BY_NAME) - set(RUNTIME_PARAMETERS))
    return EstimatorSettings(params, imm, tracker, min_hits, str(values["frame_id"]), model, ignored)


def _require_in_range(p: Parameter, value: float, where: str | None) -> None:
    require_range(_named(p.name, where), value, p.lo, p.hi)
