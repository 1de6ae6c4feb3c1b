"""Every definition of the detection analysis (SPEC section 6), with the seed's defaults.

The defaults reproduce the seed's experiment analysis (Part II, Sections II.D.2, III.E and
IV): sigma over the DYN1 steady state ``0 <= t < 30 s``, thresholds ``3.3 sigma_e`` and
``3.7 sigma_de``, the region of interest (ROI) from 50 % of the transition (``M``) to the
button press, de/dt as a backward difference at the loop rate and the human-error
corrections of Table 8. A lab that decides otherwise writes a YAML mapping with the keys
it changes and passes it as ``trackexp analyze --definitions FILE``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.config.loader import read_yaml_mapping
from app.errors import ConfigError

__all__ = [
    "COMBINED_RULES",
    "DE_FIRST",
    "DE_METHODS",
    "Definitions",
    "definitions_from_mapping",
    "load_definitions",
]

#: how de/dt is computed: ``backward`` de[k] = (e[k] - e[k-1]) * rate (the seed's choice),
#: ``central`` de[k] = (e[k+1] - e[k-1]) * rate / 2 (not causal; offered for comparison)
DE_METHODS = ("backward", "central")
#: the first sample has no predecessor: ``nan`` leaves de[0] undefined (never triggers, left
#: out of sigma), ``pair`` copies de[1], the difference of the first sample pair
DE_FIRST = ("nan", "pair")
#: ``either`` (SPEC section 6, corrected): a run is correct when the e or the de/dt model is
#: correct; both wrong keep their shared false category, or ``FN/P``; the trigger is the
#: earliest among the correct models. ``earlier``: the combined model triggers at the earlier
#: of the two first crossings; ``later``: only once both have crossed, at the later crossing
COMBINED_RULES = ("either", "earlier", "later")


@dataclass(frozen=True)
class Definitions:
    """Definitions of the detection analysis.

    Attributes
    ----------
    steady_start_s, steady_end_s : float
        Steady-state (DYN1) window ``steady_start_s <= t < steady_end_s`` on the measurement
        clock; sigma of e and de/dt and ``rmse_ss_deg`` are computed over it.
    n_sigma_e, n_sigma_de : float
        Thresholds: the e model triggers when ``|e| > n_sigma_e * sigma_e``, the de/dt model
        when ``|de/dt| > n_sigma_de * sigma_de`` (strictly greater).
    roi_start_fraction : float
        The ROI starts when the transition sigmoid has completed this fraction
        (0.5 is its centre ``M``); also the reference of detection and trigger lags.
    scan_start_s : float
        Scanning for the first crossing starts at this time (measurement clock).
    de_method : str
        One of ``DE_METHODS``.
    de_first : str
        One of ``DE_FIRST``.
    sigma_ddof : int
        Delta degrees of freedom of sigma (0: population, 1: sample, as MATLAB's ``std``).
    table8_corrections : bool
        Apply the seed's Table 8 human-error ROI corrections.
    combined_rule : str
        One of ``COMBINED_RULES``.
    drop_repeated_runs : bool
        When a session holds several records of the same run (same session, participant,
        display and run index > 0), keep only the latest started one.
    sweep_n_min, sweep_n_max, sweep_n_step : float
        Threshold sweep: n from ``sweep_n_min`` to ``sweep_n_max`` (inclusive) in steps.
    """

    steady_start_s: float = 0.0
    steady_end_s: float = 30.0
    n_sigma_e: float = 3.3
    n_sigma_de: float = 3.7
    roi_start_fraction: float = 0.5
    scan_start_s: float = 0.0
    de_method: str = "backward"
    de_first: str = "nan"
    sigma_ddof: int = 0
    table8_corrections: bool = True
    combined_rule: str = "either"
    drop_repeated_runs: bool = True
    sweep_n_min: float = 2.0
    sweep_n_max: float = 8.0
    sweep_n_step: float = 0.1

    def __post_init__(self) -> None:
        problem = _problem(self)
        if problem is not None:
            key, expected = problem
            raise ValueError(f"{key}: {expected}")

    def as_dict(self) -> dict[str, Any]:
        """The definitions as a plain mapping (for the report)."""
        return dataclasses.asdict(self)


def _problem(d: Definitions) -> tuple[str, str] | None:
    """The first invalid value as (key, what was expected), or None."""
    for name in ("steady_start_s", "steady_end_s", "scan_start_s"):
        if not math.isfinite(getattr(d, name)):
            return name, "a finite number of seconds"
    if d.steady_end_s <= d.steady_start_s:
        return "steady_end_s", f"greater than steady_start_s ({d.steady_start_s})"
    for name in ("n_sigma_e", "n_sigma_de", "sweep_n_min", "sweep_n_max", "sweep_n_step"):
        value = getattr(d, name)
        if not (math.isfinite(value) and value > 0):
            return name, "a positive number"
    if not 0.0 < d.roi_start_fraction < 1.0:
        return "roi_start_fraction", "a fraction strictly between 0 and 1"
    if d.sweep_n_max < d.sweep_n_min:
        return "sweep_n_max", f"at least sweep_n_min ({d.sweep_n_min})"
    if d.de_method not in DE_METHODS:
        return "de_method", f"one of {', '.join(DE_METHODS)}"
    if d.de_first not in DE_FIRST:
        return "de_first", f"one of {', '.join(DE_FIRST)}"
    if d.combined_rule not in COMBINED_RULES:
        return "combined_rule", f"one of {', '.join(COMBINED_RULES)}"
    if d.sigma_ddof not in (0, 1):
        return "sigma_ddof", "0 or 1"
    return None


def _coerce(source: str, key: str, value: Any, default: Any) -> Any:
    """Check one YAML value against the type of its default."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(source, key, f"a number, got {value!r}")
        return float(value)
    if not isinstance(value, str):
        raise ConfigError(source, key, f"a string, got {value!r}")
    return value


def definitions_from_mapping(mapping: Mapping[str, Any], source: str = "<mapping>") -> Definitions:
    """Build definitions from a mapping of the keys to change.

    Parameters
    ----------
    mapping : mapping
        Keys are field names of `Definitions`; the others keep their defaults.
    source : str
        Name used in error messages (the file).

    Raises
    ------
    ConfigError
        Unknown key, wrong type or value out of range; names the source and the key.
    """
    defaults = Definitions()
    known = {f.name for f in dataclasses.fields(Definitions)}
    values: dict[str, Any] = {}
    for key, value in mapping.items():
        if key not in known:
            raise ConfigError(
                source, str(key), f"unknown key; known keys are {', '.join(sorted(known))}"
            )
        values[key] = _coerce(source, key, value, getattr(defaults, key))
    try:
        candidate = Definitions(**{**defaults.as_dict(), **values})
    except ValueError as exc:
        key, _, expected = str(exc).partition(": ")
        raise ConfigError(source, key, expected) from None
    return candidate


def load_definitions(path: str | Path | None) -> Definitions:
    """Load analysis definitions from a YAML file (a mapping of the keys to change).

    Parameters
    ----------
    path : str, path-like or None
        The YAML file; None gives the seed's defaults.

    Returns
    -------
    Definitions

    Raises
    ------
    ConfigError
        Missing or unreadable file, malformed YAML, not a mapping, unknown key, wrong type
        or out-of-range value; the message names the file and the key.
    """
    if path is None:
        return Definitions()
    source = str(path)
    data = read_yaml_mapping(Path(path), "a YAML definitions file")
    if not data:
        return Definitions()
    return definitions_from_mapping(data, source)
