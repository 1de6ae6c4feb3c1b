"""Study definitions as YAML files: ``trackexp simulate --study FILE.yaml`` (docs/studies.md).

A study file is a mapping of the keys of :class:`StudySpec` (every key optional, the
defaults are the seed's study ``patel2024``), with an optional ``parts`` mapping: each part
is the same study with some keys changed (for instance the two directions DYN12 and DYN21
of one grid of transition times), run into its own sub-folder. The file is validated by
pydantic as the rest of the configuration is (``app.config.loader``): one line naming the
file and the key, exit status 2.

Studies shipped with the package (``app/simulate/studies/*.yaml``) load by name
(``--study rates``), the built-in ``patel2024`` is ``app.simulate.study.STUDIES``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass as std_dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, Strict, model_validator
from pydantic.dataclasses import dataclass

from app.analysis.definitions import DetectionModelSpec, definitions_from_mapping
from app.analysis.models import resolve_models
from app.config.loader import read_yaml_mapping, validate_mapping
from app.dynamics.controlled_element import DYN1_SIMULATION, DYN2_SIMULATION
from app.errors import ConfigError, UserError
from app.pilot.model import VAR_DYN1, VAR_DYN2
from app.simulate.scoring import rate_for_transition_time
from app.simulate.study import SIMULATED_SIGNALS, STUDIES, Study

__all__ = [
    "StudyDefinition",
    "StudySpec",
    "load_study",
    "shipped_studies",
    "study_from_spec",
]

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)
_Pos = Annotated[float, Strict(), Field(gt=0, le=1e4)]
_Rate = Annotated[float, Strict(), Field(gt=0, le=1e4)]
_Seconds = Annotated[float, Strict(), Field(ge=0, le=3600)]
_Shift = Annotated[float, Strict(), Field(ge=-600, le=600)]
_Fraction = Annotated[float, Strict(), Field(gt=0, lt=1)]
_Degrees = Annotated[float, Strict(), Field(gt=-180, le=180)]
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,39}")
#: the threshold sweep of Table 5 re-scores every case per step
MAX_GRID_STEPS = 1000


@dataclass(frozen=True, config=_STRICT)
class CESpec:
    """A controlled element ``K_c / (s (s + omega_b))``: gain [-] and break frequency [rad/s]."""

    K_c: _Pos
    omega_b: Annotated[float, Strict(), Field(ge=0, le=1e4)]


@dataclass(frozen=True, config=_STRICT)
class PilotSpec:
    """A VAR pilot (Table 1): crossover frequency [rad/s] and effective delay [s]; K_p solved."""

    omega_c: Annotated[float, Strict(), Field(gt=0, le=100)]
    tau_e: Annotated[float, Strict(), Field(gt=0, le=2)]


@dataclass(frozen=True, config=_STRICT)
class GridSpec:
    """The threshold sweep ``start, start + step, ..., stop`` (multiples of sigma)."""

    start: Annotated[float, Strict(), Field(gt=0, le=1000)] = 2.0
    stop: Annotated[float, Strict(), Field(gt=0, le=1000)] = 8.0
    step: Annotated[float, Strict(), Field(gt=0, le=1000)] = 0.1

    def values(self) -> tuple[float, ...]:
        """The grid; each value the float nearest its decimal (2.0 + 3 * 0.1 is 2.3)."""
        n = math.floor((self.stop - self.start) / self.step + 1e-9) + 1
        return tuple(round(self.start + k * self.step, 9) for k in range(n))


def _ce(spec: CESpec) -> tuple[float, float]:
    return (spec.K_c, spec.omega_b)


@dataclass(frozen=True, config=_STRICT)
class StudySpec:
    """Every key of a study file (docs/studies.md); defaults are the seed's ``patel2024``.

    Attributes
    ----------
    name : str
        Study name (default: the file name).
    description : str
    ce_before, ce_after : CESpec
        The CE before and after the transition (default the seed's 90/20 -> 30/0.2).
    pilot_before, pilot_after : PilotSpec or None
        The VAR pilots; None: the seed's for its DYN1 or DYN2 CE (required for another CE).
    G : list of float or None
        CE transition rates [1/s] (default the seed's five).
    transition_s : list of float or None
        Instead of G: transition times T_tr [s] (5 % to 95 %); ``G = 2 ln 19 / T_tr``.
    G_pilot : list of float
        Pilot transition rates [1/s].
    kp_mult, dM, P_n : list of float
        Gain multipliers, pilot delays M_pilot - M_CE [s], remnant fractions.
    realizations, runs : int
        Forcing realizations (Table 4: 1..10) and noise runs per realization.
    duration_s, dt, M_ce : float
        Run length, step and CE sigmoid centre [s] (simulation clock).
    sigma_window : list of float
        Steady-state window ``[start, end)`` [s] of sigma.
    scan_start : float
        Start of the threshold scan [s].
    roi_limit_deg : float
        The margin that starts a ROI of reduced stability [deg].
    roi_gain_deg : float or None
        The rise of the margin that starts a ROI of increased stability [deg] (None: none).
    n_grid : GridSpec
        The Table 5 sweep.
    thresholds : dict
        ``{e: n, de: n}``: the thresholds of the models that leave them ``null``.
    detection_models : dict
        Inline models, as in the analysis definitions (``app.analysis.definitions``).
    models : list of str
        Models scored: ``e``, ``de`` (the seed's single-signal models), the analysis's
        built-in models, or names from ``detection_models``.
    e_lowpass_hz : float
        Cut-off of ``e_lp`` [Hz].
    onset_drop_pct : float
        Points below the plateau that mark the onset of decreased accuracy.
    delay, ce_gain_on, tn_rule, tv_scheme : str
        As ``trackexp simulate``'s flags.
    parts : dict or None
        Part name -> keys changed for that part (not ``parts`` or ``name``).
    """

    name: str | None = None
    description: str = ""
    ce_before: CESpec = CESpec(*DYN1_SIMULATION)
    ce_after: CESpec = CESpec(*DYN2_SIMULATION)
    pilot_before: PilotSpec | None = None
    pilot_after: PilotSpec | None = None
    G: list[_Rate] | None = None
    transition_s: list[Annotated[float, Strict(), Field(gt=0, le=600)]] | None = None
    G_pilot: list[_Rate] = Field(default_factory=lambda: [0.5, 2.94, 5.88, 50.0, 100.0])
    kp_mult: list[Annotated[float, Strict(), Field(gt=0, le=100)]] = Field(
        default_factory=lambda: [0.25, 0.5, 0.75, 1.0]
    )
    dM: list[_Shift] = Field(default_factory=lambda: [0.0, 3.0, 6.0])
    P_n: list[_Fraction] = Field(default_factory=lambda: [0.05, 0.10, 0.15, 0.20])
    realizations: Annotated[int, Strict(), Field(ge=1, le=10)] = 10
    runs: Annotated[int, Strict(), Field(ge=1, le=10000)] = 10
    duration_s: Annotated[float, Strict(), Field(gt=0, le=3600)] = 120.0
    dt: Annotated[float, Strict(), Field(gt=0, le=0.1)] = 0.01
    M_ce: _Seconds = 75.0
    sigma_window: list[_Seconds] = Field(default_factory=lambda: [30.0, 60.0])
    scan_start: _Seconds = 30.0
    roi_limit_deg: _Degrees = 15.0
    roi_gain_deg: Annotated[float, Strict(), Field(gt=0, le=180)] | None = 10.0
    n_grid: GridSpec = GridSpec()
    thresholds: dict[Literal["e", "de"], Annotated[float, Strict(), Field(gt=0, le=1000)]] = Field(
        default_factory=dict
    )
    detection_models: dict[str, DetectionModelSpec] = Field(default_factory=dict)
    models: list[str] = Field(default_factory=lambda: ["e", "de"])
    e_lowpass_hz: Annotated[float, Strict(), Field(gt=0, le=50)] = 1.0
    onset_drop_pct: Annotated[float, Strict(), Field(gt=0, le=100)] = 5.0
    delay: Literal["pade2", "exact"] = "pade2"
    ce_gain_on: Literal["output", "input"] = "output"
    tn_rule: Literal["exclude", "dyn1", "fn", "mixed"] = "mixed"
    tv_scheme: Literal["parameters", "matrices"] = "parameters"
    parts: dict[str, dict[str, Any]] | None = None

    @model_validator(mode="after")
    def _consistent(self) -> StudySpec:
        # "@key: ..." names the field the message belongs to (app.config.loader)
        if self.name is not None and not _NAME.fullmatch(self.name):
            raise ValueError("@name: a letter, then letters, digits, - or _ (at most 40)")
        if (self.G is None) == (self.transition_s is None):
            raise ValueError("@G: give either G (rates, 1/s) or transition_s (seconds), not both")
        for key in ("G", "transition_s", "G_pilot", "kp_mult", "dM", "P_n", "models"):
            v = getattr(self, key)
            if v is not None and not v:
                raise ValueError(f"@{key}: at least one value")
            if v is not None and len(set(v)) != len(v):
                raise ValueError(f"@{key}: each value once")
        lo, hi = [*self.sigma_window, math.nan, math.nan][:2]
        if len(self.sigma_window) != 2 or not 0 <= lo < hi <= self.duration_s:
            raise ValueError(
                f"@sigma_window: [start, end] with 0 <= start < end <= duration_s "
                f"({self.duration_s:g})"
            )
        if not self.scan_start < self.M_ce:
            raise ValueError(f"@scan_start: before M_ce ({self.M_ce:g} s)")
        last = self.M_ce + max(self.dM)
        if not self.M_ce + min(self.dM) > self.scan_start or not last < self.duration_s:
            raise ValueError(
                f"@dM: M_ce + dM must lie after scan_start ({self.scan_start:g} s) and before "
                f"duration_s ({self.duration_s:g} s)"
            )
        if self.n_grid.stop < self.n_grid.start:
            raise ValueError("@n_grid.stop: at least n_grid.start")
        if (self.n_grid.stop - self.n_grid.start) / self.n_grid.step > MAX_GRID_STEPS:
            raise ValueError(f"@n_grid.step: at most {MAX_GRID_STEPS} steps")
        if self.tv_scheme == "matrices" and self.delay != "pade2":
            raise ValueError("@tv_scheme: 'matrices' needs delay 'pade2'")
        for part, keys in (self.parts or {}).items():
            if not _NAME.fullmatch(part):
                raise ValueError(f"@parts: part name {part!r}: a letter, then letters, digits")
            bad = sorted(set(keys) & {"parts", "name"})
            if bad:
                raise ValueError(f"@parts.{part}.{bad[0]}: not allowed in a part")
        return self


@std_dataclass(frozen=True)
class StudyDefinition:
    """A loaded study: its name, source and parts (one part: run into ``--out`` itself).

    Attributes
    ----------
    name : str
    source : str
        The file (or ``built-in``).
    parts : tuple of (str, Study)
        Part name -> study; a study without ``parts`` has one part, named after it.
    has_parts : bool
        Whether the file defines ``parts`` (each then runs into ``--out/PART``).
    """

    name: str
    source: str
    parts: tuple[tuple[str, Study], ...]
    has_parts: bool


_SEED_PILOTS = {DYN1_SIMULATION: VAR_DYN1, DYN2_SIMULATION: VAR_DYN2}


def _pilot(spec: PilotSpec | None, ce: tuple[float, float], key: str, source: str) -> Any:
    if spec is not None:
        return (spec.omega_c, spec.tau_e)
    if ce in _SEED_PILOTS:
        return _SEED_PILOTS[ce]
    raise ConfigError(
        source,
        key,
        f"required: the CE {ce[0]:g}/(s(s+{ce[1]:g})) is not the seed's DYN1 (90, 20) or DYN2 "
        "(30, 0.2), whose VAR pilots are known; expected {omega_c: rad/s, tau_e: s}",
    )


def study_from_spec(spec: StudySpec, name: str, source: str) -> Study:
    """The :class:`Study` of a validated file (one part).

    Raises
    ------
    ConfigError
        A model name unknown, a model signal not simulated, a pilot missing.
    """
    inline: dict[str, Any] = {
        "e": DetectionModelSpec(signals={"e": None}),
        "de": DetectionModelSpec(signals={"de": None}),
    }
    inline.update(spec.detection_models)
    defs = definitions_from_mapping(
        {
            "n_sigma_e": spec.thresholds.get("e", 3.3),
            "n_sigma_de": spec.thresholds.get("de", 3.7),
            "e_lowpass_hz": spec.e_lowpass_hz,
            "detection_models": {k: _plain_model(v) for k, v in inline.items()},
        },
        source,
    )
    try:
        models = tuple(resolve_models(defs, spec.models))
    except ConfigError as exc:
        raise ConfigError(source, f"models: {exc.key}", exc.expected) from None
    for m in models:
        bad = [s for s in m.signals if s not in SIMULATED_SIGNALS]
        if bad:
            raise ConfigError(
                source,
                f"models: {m.name}",
                f"signal {bad[0]} is not simulated (the Monte-Carlo kernel keeps e; y = f_t - e); "
                f"expected signals of {', '.join(SIMULATED_SIGNALS)}",
            )
    dyn1, dyn2 = _ce(spec.ce_before), _ce(spec.ce_after)
    if spec.G is not None:
        G = tuple(spec.G)
    else:
        G = tuple(rate_for_transition_time(t) for t in spec.transition_s or ())
    try:
        return Study(
            name=name,
            dyn1=dyn1,
            dyn2=dyn2,
            var1=_pilot(spec.pilot_before, dyn1, "pilot_before", source),
            var2=_pilot(spec.pilot_after, dyn2, "pilot_after", source),
            duration_s=spec.duration_s,
            dt=spec.dt,
            M_ce=spec.M_ce,
            G_ce=G,
            G_pilot=tuple(spec.G_pilot),
            kp_mult=tuple(spec.kp_mult),
            dM=tuple(spec.dM),
            P_n=tuple(spec.P_n),
            realizations=spec.realizations,
            runs=spec.runs,
            delay=spec.delay,
            ce_gain_on=spec.ce_gain_on,
            sigma_window=(spec.sigma_window[0], spec.sigma_window[1]),
            scan_start=spec.scan_start,
            roi_limit_deg=spec.roi_limit_deg,
            n_grid=spec.n_grid.values(),
            tn_rule=spec.tn_rule,
            tv_scheme=spec.tv_scheme,
            models=models,
            roi_gain_deg=spec.roi_gain_deg,
            e_lowpass_hz=spec.e_lowpass_hz,
            onset_drop_pct=spec.onset_drop_pct,
            description=spec.description,
        )
    except ValueError as exc:
        raise ConfigError(source, "", str(exc)) from None


def _plain_model(m: DetectionModelSpec) -> dict[str, Any]:
    out: dict[str, Any] = {"signals": dict(m.signals)}
    for key in ("rule", "weights", "weights_by_G"):
        if getattr(m, key) is not None:
            out[key] = getattr(m, key)
    return out


def shipped_studies() -> dict[str, Path]:
    """Studies shipped in ``app/simulate/studies``: name -> file."""
    folder = resources.files("app.simulate") / "studies"
    out: dict[str, Path] = {}
    for entry in folder.iterdir():
        if entry.name.endswith(".yaml"):
            out[entry.name[: -len(".yaml")]] = Path(str(entry))
    return dict(sorted(out.items()))


def _validate(data: dict[str, Any], source: str) -> StudySpec:
    return validate_mapping(StudySpec, data, source)


def load_study(arg: str) -> StudyDefinition:
    """The study ``arg``: a built-in name, a shipped name, or a YAML file.

    Raises
    ------
    UserError
        An unknown name; ConfigError for a missing, malformed or invalid file (one line
        naming the file and the key).
    """
    if arg in STUDIES:
        return StudyDefinition(arg, "built-in", ((arg, STUDIES[arg]),), False)
    shipped = shipped_studies()
    looks_like_file = arg.endswith((".yaml", ".yml")) or "/" in arg
    if not looks_like_file:
        if arg not in shipped:
            known = sorted({*STUDIES, *shipped})
            raise UserError(
                f"--study {arg!r}: unknown study; expected one of {', '.join(known)} or a "
                "study file (.yaml)"
            )
        path = shipped[arg]
    else:
        path = Path(arg)
        if not path.exists() and path.parent == Path(".") and path.stem in shipped:
            # the issue's and the docs' `--study rates.yaml` from any folder: a file of that
            # name in the working folder still comes first
            path = shipped[path.stem]
    source = str(path)
    data = read_yaml_mapping(path, "a study file")
    spec = _validate(data, source)
    name = spec.name or path.stem
    if not spec.parts:
        return StudyDefinition(name, source, ((name, study_from_spec(spec, name, source)),), False)
    base = {k: v for k, v in data.items() if k != "parts"}
    parts = []
    for part, keys in spec.parts.items():
        merged = {**base, **keys}
        # G and transition_s are alternatives: a part giving one replaces the other
        for a, b in (("G", "transition_s"), ("transition_s", "G")):
            if a in keys and b not in keys:
                merged.pop(b, None)
        try:
            pspec = _validate(merged, source)
        except ConfigError as exc:
            top = exc.key.split(".")[0].split("[")[0]
            key = f"parts.{part}.{exc.key}" if top in keys else exc.key
            raise ConfigError(source, key, exc.expected) from None
        pname = f"{name}.{part}"
        parts.append((part, study_from_spec(pspec, pname, source)))
    return StudyDefinition(name, source, tuple(parts), True)
