"""Study protocols: the pydantic v2 schema and a YAML loader whose errors name the field.

A protocol defines a study once: trial timing, device, stylus model, controller
weights, the assistance modes, safety limits, the target trajectory, the
questionnaires and the simulated participant population.  Unknown keys are
refused everywhere (``extra="forbid"``), so a misspelt key is an error, not a
silently ignored setting.

Units are in the field names (``_s``, ``_hz``, ``_m``, ``_N``, ``_kg``,
``_Ns_per_m`` ...) or in the field's description.

Loading errors read ``<field path>: <reason>, got <value> (line N)``, for example
``modes[3].tau: must be >= 0, got -1 (line 42)``.  :func:`load_protocol` raises
:class:`~softnash_study.errors.ProtocolError` for every failure: missing,
unreadable, binary or empty files, YAML syntax errors and schema violations.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from pathlib import Path
from typing import Annotated, Literal, Optional, Union

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from softnash_study.config.contrasts import Analysis, check_against_modes
from softnash_study.config.device import DeviceSettings, Omega6Settings, SimSettings  # noqa: F401  (re-exported)
from softnash_study.config.lsl import Lsl
from softnash_study.config.participant_info import ParticipantInfoForm
from softnash_study.config.procedure import Breaks, Familiarization, check_practice_modes
from softnash_study.config.protocol_base import Range, _Model, _ordered_range
from softnash_study.config.start import GoToStart
from softnash_study.config.tuning import Tuning
from softnash_study.config.yamlio import format_validation_error, parse_yaml, read_text_file
from softnash_study.devices.factory import BACKENDS
from softnash_study.errors import ProtocolError

MODE_NAME = re.compile(r"^[A-Z][A-Z0-9_]*$")
QUESTIONNAIRE_NAME = re.compile(r"^[a-z][a-z0-9_]*$")

# A weight is a scalar (times I3), a 3-vector (diagonal) or a 3x3 matrix.
Weight3 = Union[float, list[float], list[list[float]]]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


def as_matrix3(value: Weight3, *, field: str) -> np.ndarray:
    """Turn a protocol weight into a 3x3 float array.

    A scalar ``w`` gives ``w*I``, a 3-vector ``d`` gives ``diag(d)``, a 3x3 nested list
    is taken as is.  Any other shape raises ``ValueError`` naming ``field``.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (ValueError, TypeError):
        raise ValueError("the rows of a matrix must all have the same length") from None
    if arr.ndim == 0:
        return np.diag(np.full(3, float(arr)))
    if arr.shape == (3,):
        return np.diag(arr)
    if arr.shape == (3, 3):
        return arr.copy()
    raise ValueError(f"expected a scalar, a 3-vector or a 3x3 matrix but found shape {arr.shape}")


def as_vector3(value: Union[float, list[float]]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(3, float(arr))
    return arr.copy()


def _check_weight(value: Weight3, *, positive_definite: bool, symmetric: bool = True) -> Weight3:
    m = as_matrix3(value, field="")
    if not np.all(np.isfinite(m)):
        raise ValueError("must be finite")
    if symmetric and not np.allclose(m, m.T, rtol=1e-9, atol=1e-12):
        raise ValueError("must be symmetric")
    eig = np.linalg.eigvalsh(0.5 * (m + m.T))
    if positive_definite and eig.min() <= 0:
        raise ValueError(f"must be positive definite (smallest eigenvalue {eig.min():.3g})")
    if not positive_definite and eig.min() < -1e-12:
        raise ValueError(f"must be positive semidefinite (smallest eigenvalue {eig.min():.3g})")
    return value


def _positive_vec(value: Union[float, list[float]]) -> Union[float, list[float]]:
    arr = np.asarray(value, dtype=float)
    if arr.ndim not in (0, 1) or (arr.ndim == 1 and arr.shape != (3,)):
        raise ValueError(f"expected a scalar or a 3-vector but found shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError("must be > 0")
    return value




# --------------------------------------------------------------------------- study


class Study(_Model):
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", description="Study identifier; used in file names.")
    seed: int = Field(ge=0, description="Study seed: schedules, trial seeds and simulated participants derive from it.")
    description: str = ""
    # Where the study's files are, relative to the protocol file (default: schedules/, data/
    # and pilot/ beside the protocol's folder).  Not part of the protocol's hash: moving a
    # study's folders changes no setting of the experiment.
    schedules_dir: Optional[str] = Field(None, exclude=True, min_length=1,
                                         description="Folder of the study's schedules, relative to the protocol file.")
    data_dir: Optional[str] = Field(None, exclude=True, min_length=1,
                                    description="Folder of participant files, relative to the protocol file.")
    pilot_dir: Optional[str] = Field(None, exclude=True, min_length=1,
                                     description="Folder of pilot sessions (--pilot), relative to the protocol file.")


class Trial(_Model):
    duration_s: float = Field(gt=0, le=3600, description="Length of one tracking trial, seconds.")
    sample_rate_hz: float = Field(gt=0, le=10000, description="Servo (and recording) rate, Hz.")
    fade_in_s: float = Field(0.5, ge=0, description="Raised-cosine force fade-in at the start, seconds.")
    fade_out_s: float = Field(0.5, ge=0, description="Raised-cosine force fade-out at the end, seconds.")
    countdown_s: float = Field(3.0, ge=0, description="Countdown shown before each trial, seconds.")

    @model_validator(mode="after")
    def _fades_fit(self) -> "Trial":
        if self.fade_in_s + self.fade_out_s > self.duration_s:
            raise ValueError(
                f"fade_in_s + fade_out_s must not exceed duration_s, got {self.fade_in_s} + {self.fade_out_s} > {self.duration_s}"
            )
        return self

    @property
    def dt(self) -> float:
        return 1.0 / self.sample_rate_hz

    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s * self.sample_rate_hz))


class Stylus(_Model):
    """Per-axis mass-damper model m p'' = F - b p' of the hand-held end effector."""

    mass_kg: Union[float, list[float]] = Field(description="Effective mass per axis, kg (scalar or 3-vector).")
    damping_Ns_per_m: Union[float, list[float]] = Field(description="Viscous damping per axis, N s/m (scalar or 3-vector).")

    _pos = field_validator("mass_kg", "damping_Ns_per_m")(lambda cls, v: _positive_vec(v))


class Classic(_Model):
    """The classic virtual fixture: a high-gain PD on the tracking error, F = -kp (p-q) - kd (p'-q')."""

    stiffness_N_per_m: Union[float, list[float]] = Field(description="PD stiffness per axis, N/m.")
    damping_Ns_per_m: Union[float, list[float]] = Field(description="PD damping per axis, N s/m.")

    _pos = field_validator("stiffness_N_per_m", "damping_Ns_per_m")(lambda cls, v: _positive_vec(v))


class HumanCost(_Model):
    """The human player's stage cost l_h = e' Q_h e + u_h' R_h u_h (u_h: the hand's force, N)."""

    Q_h: Weight3 = Field(description="Weight on position error, 1/m^2.")
    Q_h_velocity: Weight3 = Field(0.0, description="Weight on velocity error, s^2/m^2.")
    R_h: Weight3 = Field(description="Weight on the hand's force, 1/N^2.")

    _psd = field_validator("Q_h", "Q_h_velocity")(lambda cls, v: _check_weight(v, positive_definite=False))
    _pd = field_validator("R_h")(lambda cls, v: _check_weight(v, positive_definite=True))


class Controller(_Model):
    """Weights of the robot player (the fixture) and the human command model.

    Stage cost l_r = e'Q_r e + u_r'R_r u_r + tau (u_r - alpha u_h)' S (u_r - alpha u_h).
    """

    Q_r: Weight3 = Field(description="Robot weight on position error e = p - q, 1/m^2.")
    Q_r_velocity: Weight3 = Field(0.0, description="Optional robot weight on velocity error, s^2/m^2.")
    R_r: Weight3 = Field(description="Robot effort weight (> 0), 1/N^2.")
    S: Weight3 = Field(description="Action-space metric of the soft attraction (> 0), 1/N^2.")
    alpha: Weight3 = Field(description="Nominal blend with the human command (scalar, diagonal or 3x3).")
    human_command_gain_Ns_per_m: float = Field(
        gt=0, description="u_h = gain * stylus velocity, N s/m (the paper's 'raw device velocity scaled by a gain')."
    )
    value_function: Literal["literal", "inflated"] = Field(
        "literal",
        description=(
            "literal: one P_r from the DARE with R_r, H(tau) = R_r + tau S + B'P_r B per mode (the paper as written); "
            "inflated: P_r(tau) from the DARE with R_r + tau S, per mode."
        ),
    )
    classic: Classic
    human: HumanCost

    _psd = field_validator("Q_r", "Q_r_velocity")(lambda cls, v: _check_weight(v, positive_definite=False))
    _pd = field_validator("R_r", "S")(lambda cls, v: _check_weight(v, positive_definite=True))

    @field_validator("alpha")
    @classmethod
    def _alpha(cls, v: Weight3) -> Weight3:
        m = as_matrix3(v, field="alpha")
        if not np.all(np.isfinite(m)):
            raise ValueError("must be finite")
        return v


class ModeOverrides(_Model):
    """Per-mode replacements of controller settings (anything not given comes from ``controller``)."""

    Q_r: Optional[Weight3] = None
    Q_r_velocity: Optional[Weight3] = None
    R_r: Optional[Weight3] = None
    S: Optional[Weight3] = None
    alpha: Optional[Weight3] = None
    human_command_gain_Ns_per_m: Optional[float] = Field(None, gt=0)
    value_function: Optional[Literal["literal", "inflated"]] = None
    classic: Optional[Classic] = None

    _psd = field_validator("Q_r", "Q_r_velocity")(
        lambda cls, v: v if v is None else _check_weight(v, positive_definite=False))
    _pd = field_validator("R_r", "S")(lambda cls, v: v if v is None else _check_weight(v, positive_definite=True))

    @field_validator("alpha")
    @classmethod
    def _alpha(cls, v):
        return v if v is None else Controller._alpha(v)


class Mode(_Model):
    name: str = Field(description="Mode label, upper case: CLASSIC, NASH_<tau>, NONE, ...")
    kind: Literal["softnash", "classic", "none"]
    tau: Optional[float] = Field(None, ge=0, description="Softness tau >= 0 (softnash modes only).")
    overrides: ModeOverrides = ModeOverrides()

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not MODE_NAME.match(v):
            raise ValueError("must be upper case letters, digits and '_', starting with a letter")
        return v

    @field_validator("tau")
    @classmethod
    def _finite_tau(cls, v: Optional[float]) -> Optional[float]:
        if v is not None and not math.isfinite(v):
            raise ValueError("must be finite")
        return v

    @model_validator(mode="after")
    def _tau_matches_kind(self) -> "Mode":
        if self.kind == "softnash" and self.tau is None:
            raise ValueError("tau is required for a softnash mode")
        if self.kind != "softnash" and self.tau is not None:
            raise ValueError(f"tau applies only to softnash modes, not to kind {self.kind!r}")
        return self


class Workspace(_Model):
    min_m: Vec3 = Field(description="Lower corner of the workspace box, m (device frame).")
    max_m: Vec3 = Field(description="Upper corner of the workspace box, m.")

    @model_validator(mode="after")
    def _ordered(self) -> "Workspace":
        for i, (lo, hi) in enumerate(zip(self.min_m, self.max_m)):
            if not lo < hi:
                raise ValueError(f"min_m[{i}] must be < max_m[{i}], got {lo} >= {hi}")
        return self

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.min_m) + np.asarray(self.max_m))

    @property
    def half_size(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.max_m) - np.asarray(self.min_m))


class Safety(_Model):
    max_force_N: float = Field(gt=0, description="Bound on ||F||, N; never above the device's limit.")
    max_velocity_m_s: float = Field(1.0, gt=0, description="A stylus faster than this aborts the trial with zero force, m/s.")
    workspace: Workspace
    watchdog_late_s: float = Field(
        0.005, gt=0, description="A servo step later than this beyond its deadline is sent zero force and marked, s."
    )
    passivity: Optional[Literal["off", "observe", "control"]] = Field(
        None, description="Time-domain passivity (docs/controller.md): off; observe (record the fixture's energy, "
        "flag samples where it gave out more than it took in); control (also add the damping that dissipates the "
        "excess). null (the default): observe.")
    passivity_damping_max_Ns_per_m: Optional[float] = Field(
        None, gt=0, description="Largest damping the passivity controller adds, N s/m (null: 10).")
    allow_active_modes: Optional[bool] = Field(
        None, description="true lets a hardware run use a mode that puts energy into a released stylus with zero "
        "device damping (`softnash gains`); null or false: refused.")

    @field_validator("passivity", mode="before")
    @classmethod
    def _yaml_off(cls, v):
        """An unquoted ``off`` is YAML 1.1's false: it means ``off`` here."""
        return "off" if v is False else v

    @property
    def passivity_mode(self) -> str:
        """``passivity`` with its default filled in (``observe``)."""
        return self.passivity or "observe"

    @property
    def passivity_max_damping(self) -> float:
        """``passivity_damping_max_Ns_per_m`` with its default filled in (10 N s/m)."""
        return self.passivity_damping_max_Ns_per_m or 10.0


class Target(_Model):
    """Smooth pseudo-random target path: bounded random walk, low-pass filtered, soft-saturated to the box."""

    amplitude_m: Union[float, list[float]] = Field(description="RMS excursion per axis around the box centre, m.")
    bandwidth_hz: float = Field(gt=0, le=5, description="Cut-off of the low-pass filter on the random walk, Hz.")
    filter_order: int = Field(2, ge=1, le=6, description="Order of the critically damped low-pass filter.")
    margin_m: float = Field(0.01, ge=0, description="Distance kept from the workspace walls by the saturation, m.")
    start_at_center_s: float = Field(1.0, ge=0, description="The path starts at the box centre and blends in over this time, s.")

    _pos = field_validator("amplitude_m")(lambda cls, v: _positive_vec(v))


class QuestionnaireRef(_Model):
    name: str = Field(description="Questionnaire id: 'soas', 'tlx' or a custom one defined in 'file'.")
    file: Optional[str] = Field(None, description="YAML item definitions replacing the built-in ones (relative to the protocol).")
    extra_items_file: Optional[str] = Field(None, description="YAML items appended to the built-in ones.")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not QUESTIONNAIRE_NAME.match(v):
            raise ValueError("must be lower case letters, digits and '_'")
        return v


class Population(_Model):
    """Ranges [low, high] from which each simulated participant is drawn (uniformly, per-participant seed).

    Defaults and their sources are documented in docs/simulated-participant.md.
    """

    delay_s: Range = Field([0.16, 0.24], description="Perception-reaction delay, s.")
    neuromuscular_lag_s: Range = Field([0.08, 0.12], description="First-order neuromuscular time constant, s.")
    motor_noise_ratio: Range = Field([0.05, 0.12], description="Signal-dependent motor noise: std / |force|.")
    remnant_N: Range = Field([0.05, 0.15], description="Std of the low-passed remnant force, N.")
    anticipation: Range = Field([0.6, 0.9], description="Share of the perception delay compensated by extrapolation (0..1).")
    anticipation_bandwidth_hz: Range = Field([0.8, 1.5], description="Bandwidth of the target-velocity estimate, Hz.")
    effort_scale: Range = Field([0.7, 1.4], description="Scales R_h: >1 a lazier, <1 a keener operator.")
    arm_mass_kg: Range = Field([0.8, 1.2], description="Effective hand-arm mass added to the stylus, kg.")
    arm_damping_Ns_per_m: Range = Field([4.0, 8.0], description="Passive (undelayed) hand-arm damping, N s/m.")
    deviation_rate_per_min: Range = Field([3.0, 6.0], description="Rate of deliberate off-target excursions, 1/min.")
    deviation_duration_s: Range = Field([1.0, 3.0], description="Duration of one excursion, s.")
    deviation_amplitude_m: Range = Field([0.01, 0.02], description="Distance aimed off the target during an excursion, m.")
    stiffening: Range = Field([1.5, 3.0], description="Gain factor of the arm during an excursion (co-contraction).")

    _ordered = field_validator("*")(lambda cls, v: _ordered_range(v))

    @model_validator(mode="after")
    def _bounds(self) -> "Population":
        nonneg = ["delay_s", "neuromuscular_lag_s", "motor_noise_ratio", "remnant_N", "anticipation", "arm_mass_kg",
                  "arm_damping_Ns_per_m", "deviation_rate_per_min", "deviation_duration_s", "deviation_amplitude_m"]
        for name in nonneg:
            if getattr(self, name)[0] < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.anticipation[1] > 1:
            raise ValueError(f"anticipation must lie in [0, 1], got {self.anticipation}")
        for name in ("anticipation_bandwidth_hz", "effort_scale", "stiffening"):
            if getattr(self, name)[0] <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        return self


class Protocol(_Model):
    """A whole study protocol (the root of a protocol YAML file)."""

    schema_version: Literal[1] = 1
    study: Study
    trial: Trial
    device: DeviceSettings = DeviceSettings()
    stylus: Stylus
    controller: Controller
    modes: list[Mode] = Field(min_length=1)
    safety: Safety
    target: Target
    questionnaires: list[QuestionnaireRef] = Field(default_factory=lambda: [QuestionnaireRef(name="soas"), QuestionnaireRef(name="tlx")])
    population: Population = Population()
    lsl: Optional[Lsl] = Field(None, description="Lab Streaming Layer outlets and recorded streams (docs/lsl.md).")
    tuning: Optional[Tuning] = Field(None, description="Online tuning of tau per participant (docs/tuning.md); absent: fixed modes only.")
    start: Optional[GoToStart] = None  # null: GoToStart() (radius 10 mm, a 1 N guiding spring)
    analysis: Optional[Analysis] = Field(None, description="Planned contrasts (softnash power, docs/power.md).")
    participant_info: Optional[ParticipantInfoForm] = Field(None, description="Form asked at the start of a new session.")
    familiarization: Optional[Familiarization] = Field(None, description="Practice trials before the first trial.")
    breaks: Optional[Breaks] = Field(None, description="Rests between measured trials.")

    @model_validator(mode="after")
    def _cross_checks(self) -> "Protocol":
        names = [m.name for m in self.modes]
        for j, name in enumerate(names):
            if name in names[:j]:
                raise ValueError(f"modes[{j}].name: must be unique (also modes[{names.index(name)}].name)")
        limit = BACKENDS[self.device.backend].max_force_N
        if self.safety.max_force_N > limit:
            raise ValueError(
                f"safety.max_force_N must not exceed the {self.device.backend} limit of {limit} N, got {self.safety.max_force_N}"
            )
        check_practice_modes(self.familiarization, names, fade_s=self.trial.fade_in_s + self.trial.fade_out_s)
        q = [r.name for r in self.questionnaires]
        for j, name in enumerate(q):
            if name in q[:j]:
                raise ValueError(f"questionnaires[{j}].name: must be unique (also questionnaires[{q.index(name)}].name)")
        if self.tuning is not None:
            practice = [t.mode for t in self.familiarization.trials] if self.familiarization is not None else []
            self.tuning.check_against(mode_names=names, questionnaires=q, practice_modes=practice)
        check_against_modes(self.analysis, self.modes)
        return self

    def mode(self, name: str) -> Mode:
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(name)

    @property
    def mode_names(self) -> list[str]:
        return [m.name for m in self.modes]


# --------------------------------------------------------------------------- loading


class LoadedProtocol:
    """A validated protocol together with its source text, path and hash."""

    def __init__(self, protocol: Protocol, *, text: str, path: Optional[Path]):
        self.protocol = protocol
        self.text = text
        self.path = path
        self.sha256 = protocol_sha256(protocol)

    def __repr__(self) -> str:  # pragma: no cover - convenience
        return f"LoadedProtocol({self.protocol.study.name!r}, sha256={self.sha256[:12]})"


def canonical_json(protocol: Protocol) -> str:
    """The canonical form hashed by :func:`protocol_sha256`: the validated model (defaults
    filled in) as JSON with sorted keys and no whitespace, so comments, key order and
    formatting of the YAML do not change the hash, but every effective setting does.

    Settings that are ``None`` (an optional block or file the protocol does not use) are
    left out: ``None`` is the default of every optional setting, so nothing is lost, and a
    protocol keeps its hash (and its schedules stay valid) when a later version of the
    software adds an optional block that the protocol does not use."""
    data = protocol.model_dump(mode="json", exclude_none=True)
    return json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)


def protocol_sha256(protocol: Protocol) -> str:
    return hashlib.sha256(canonical_json(protocol).encode("utf-8")).hexdigest()


def parse_protocol(text: str, *, source: str = "<protocol>") -> Protocol:
    data, root = parse_yaml(text, source=source)
    if data is None:
        raise ProtocolError(f"{source}: empty protocol file")
    if not isinstance(data, dict):
        raise ProtocolError(f"{source}: a protocol must be a YAML mapping at the top level, got {type(data).__name__}")
    try:
        return Protocol.model_validate(data)
    except ValidationError as exc:
        raise ProtocolError(format_validation_error(exc, root, model=Protocol)) from None


def load_protocol(path: Union[str, Path]) -> LoadedProtocol:
    """Load and validate a protocol YAML file.

    Raises
    ------
    ProtocolError
        With a one-line message naming the field path, the value and the line.
    """
    path = Path(path)
    text = read_text_file(path, what="protocol file")
    protocol = parse_protocol(text, source=str(path))
    return LoadedProtocol(protocol, text=text, path=path)


def protocol_json_schema() -> dict:
    """The JSON Schema of a protocol file (for editors)."""
    schema = Protocol.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "softnash-study protocol"
    return schema
