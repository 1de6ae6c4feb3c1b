"""Detection models as data: signals of a run, each with a threshold, and a rule combining them.

A model (`DetectionModel`) names signals from `MODEL_SIGNALS`, each with its threshold
``n`` (a multiple of the signal's steady-state sigma, the window being the one of e and
de/dt) and a combination rule:

- ``either``: every signal is categorised alone (its first crossing); the run is correct
  when one of them is (TP before TN), else all their shared false category or ``FN/P``.
  With the signals e and de/dt this is the combined model of the seed's Table 9.
- ``earlier``: the model triggers at the earliest first crossing of its signals.
- ``later``: only when all have crossed, at the last of the first crossings.
- ``weighted``: with ``r_i(t) = |x_i(t) - c_i| / (n_i sigma_i)`` (a signal's ratio to its
  own threshold), the model triggers at the first ``sum_i w_i r_i(t) > 1``. The weights
  may depend on the run's transition rate G (`DetectionModelSpec.weights_by_G`).

The centre ``c`` is 0 for every signal but ``lag_uy``, whose steady-state value is a lag of
the order of the controlled element's time constant, not 0: it is thresholded about its
steady-state mean. The built-in models are `BUILTIN_MODELS`; ``e_de`` reproduces the
``combined`` columns exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any, Literal

import numpy as np

from app.analysis.definitions import MODEL_SIGNALS, Definitions, DetectionModelSpec
from app.analysis.detection import (
    CATEGORIES,
    FN_P,
    derivative,
    first_crossing,
    model_category,
    sigma,
    window_mask,
)
from app.errors import ConfigError
from app.jit import choose_loop, compile_loop
from app.record.layout import Col

__all__ = [
    "BUILTIN_MODELS",
    "DEFAULT_MODELS",
    "DetectionModel",
    "ModelResult",
    "RunSignals",
    "combine_either",
    "datasets_for",
    "evaluate_model",
    "lag_estimate",
    "lowpass",
    "prepare_kernels",
    "resolve_models",
    "run_signals",
]

#: models evaluated when ``--models`` is not given
DEFAULT_MODELS = ("e_de",)
#: the built-in models (``None`` thresholds: the definitions' ``n_sigma_e`` / ``n_sigma_de``)
BUILTIN_MODELS: dict[str, dict[str, object]] = {
    "e_de": {"signals": {"e": None, "de": None}},
    "e_de_u": {"signals": {"e": None, "de": None, "u": 3.3, "du": 3.7}, "rule": "either"},
    "e_de_u_y": {
        "signals": {"e": None, "de": None, "u": 3.3, "du": 3.7, "y": 3.3, "dy": 3.7},
        "rule": "either",
    },
    "e_lp": {"signals": {"e_lp": 3.3}, "rule": "either"},
    "e_de_lag": {"signals": {"e": None, "de": None, "lag_uy": 3.3}, "rule": "either"},
    "e_u_weighted": {
        "signals": {"e": None, "u": 3.3},
        "rule": "weighted",
        "weights": {"e": 0.6, "u": 0.6},
    },
}
#: the datasets a signal needs beyond t and e
_NEEDS: dict[str, tuple[str, ...]] = {
    "u": (Col.U,),
    "du": (Col.U,),
    "y": (Col.Y,),
    "dy": (Col.Y,),
    "ft_minus_y": (Col.FT, Col.Y),
    "lag_uy": (Col.U, Col.Y),
}


@dataclass(frozen=True)
class DetectionModel:
    """A resolved detection model.

    Attributes
    ----------
    name : str
    signals : tuple of str
        Signals of `MODEL_SIGNALS`, in the order given.
    n_sigma : tuple of float
        Threshold of each signal (multiples of its sigma).
    rule : str
        One of ``either``, ``earlier``, ``later``, ``weighted``.
    weights : tuple of float
        ``weighted``: weight of each signal.
    weights_by_G : tuple of (float, tuple of float)
        ``weighted``: per transition rate G the weights of its runs.
    """

    name: str
    signals: tuple[str, ...]
    n_sigma: tuple[float, ...]
    rule: str
    weights: tuple[float, ...] = ()
    weights_by_G: tuple[tuple[float, tuple[float, ...]], ...] = ()

    def weights_for(self, G: float) -> np.ndarray:
        """The weights of a run with transition rate `G`."""
        for g, w in self.weights_by_G:
            if G > 0 and math.isclose(g, G, rel_tol=1e-9):
                return np.asarray(w, dtype=float)
        return np.asarray(self.weights, dtype=float)

    def with_thresholds(self, n_sigma: Sequence[float]) -> DetectionModel:
        """The same model with other thresholds (what tuning changes)."""
        return DetectionModel(
            self.name, self.signals, tuple(float(n) for n in n_sigma), self.rule,
            self.weights, self.weights_by_G,
        )  # fmt: skip

    def describe(self) -> str:
        """``e 3.3 σ, de 3.7 σ; either`` (weights after a ``w``)."""
        parts = []
        for i, (s, n) in enumerate(zip(self.signals, self.n_sigma, strict=True)):
            w = f" w {self.weights[i]:g}" if self.rule == "weighted" else ""
            parts.append(f"{s} {n:g} σ{w}")
        extra = ""
        if self.weights_by_G:
            extra = "; weights per G " + ", ".join(
                f"{g:g}: " + "/".join(f"{x:g}" for x in w) for g, w in self.weights_by_G
            )
        return ", ".join(parts) + f"; {self.rule}" + extra


def _resolve(name: str, spec: DetectionModelSpec, d: Definitions) -> DetectionModel:
    signals = tuple(spec.signals)
    defaults = {"e": d.n_sigma_e, "de": d.n_sigma_de}
    n = tuple(float(defaults[s] if v is None else v) for s, v in spec.signals.items())
    rule = spec.rule or d.combined_rule
    k = len(signals)

    def vector(w: Mapping[Any, float] | None) -> tuple[float, ...]:
        base = {s: 1.0 / k for s in signals}
        if w:
            base = {s: float(w.get(s, 0.0)) for s in signals}
        return tuple(base[s] for s in signals)

    by_G: tuple[tuple[float, tuple[float, ...]], ...] = ()
    if spec.weights_by_G:
        by_G = tuple((float(g), vector(w)) for g, w in sorted(spec.weights_by_G.items()))
    weights = vector(spec.weights) if rule == "weighted" else ()
    return DetectionModel(name, signals, n, rule, weights, by_G)


def resolve_models(d: Definitions, names: Sequence[str] | None = None) -> list[DetectionModel]:
    """The models called `names` (default `DEFAULT_MODELS`), built-in or from the definitions.

    Raises
    ------
    ConfigError
        An unknown name; the message lists the known ones.
    """
    known: dict[str, DetectionModelSpec] = {
        k: DetectionModelSpec(**v)  # type: ignore[arg-type]
        for k, v in BUILTIN_MODELS.items()
    }
    known.update(d.detection_models)
    out = []
    for name in names or DEFAULT_MODELS:
        if name not in known:
            raise ConfigError(
                "--models", name, f"unknown detection model; expected one of {', '.join(known)}"
            )
        out.append(_resolve(name, known[name], d))
    return out


def datasets_for(models: Sequence[DetectionModel]) -> tuple[str, ...]:
    """Record datasets the models' signals need beyond t, e and the presses."""
    need: list[str] = []
    for m in models:
        for s in m.signals:
            for ds in _NEEDS.get(s, ()):
                if ds not in need:
                    need.append(ds)
    return tuple(need)


def lowpass(x: np.ndarray, cutoff_hz: float, rate_hz: float) -> np.ndarray:
    """Causal second-order Butterworth low-pass (``scipy.signal.butter`` + ``lfilter``).

    Causal because a person watching the display can only smooth what has been shown; the
    filter starts in its steady state for the first sample (``lfilter_zi``), so the run-in
    carries no start-up transient into the steady-state window. NaN samples are held at
    the last finite value for the filter and stay NaN in the output.
    """
    v = np.asarray(x, dtype=float)
    out = np.full(v.shape, np.nan)
    finite = np.isfinite(v)
    if not finite.any():
        return out
    if cutoff_hz >= rate_hz / 2:
        return v.copy()  # at or above Nyquist the filter passes everything
    held = v.copy()
    idx = np.where(finite, np.arange(v.size), 0)
    np.maximum.accumulate(idx, out=idx)
    held = v[idx]
    held[: int(np.argmax(finite))] = v[int(np.argmax(finite))]
    # imported here: scipy.signal brings scipy.stats, about a second of every analyze's start
    from scipy import signal as sps

    b, a = sps.butter(2, cutoff_hz, btype="low", fs=rate_hz)
    y, _ = sps.lfilter(b, a, held, zi=sps.lfilter_zi(b, a) * held[0])
    out[finite] = y[finite]
    return out


def lag_estimate(
    u: np.ndarray,
    y: np.ndarray,
    rate_hz: float,
    window_s: float,
    max_lag_s: float,
    method: Literal["auto", "compiled", "reference"] = "auto",
) -> np.ndarray:
    """Running estimate of the lag from u to the output's rate dy/dt, in seconds.

    At each sample k the lag L (0 to `max_lag_s`, one tick apart) maximising the
    normalised cross-correlation ``sum u[m - L] dy[m] / sqrt(sum u[m - L]^2 sum dy[m]^2)``
    over the last ``window_s`` seconds (m = k - W + 1 .. k) is the estimate. dy/dt and
    not y: for K/(s(s + w_b)) the rate is u through a first-order lag 1/(s + w_b), whose
    delay grows as w_b falls (DYN1 to DYN2), while y itself integrates u and correlates
    with it at every lag. Causal: only past samples enter. NaN until a full window exists.

    `method` ``compiled`` runs the lag search in a numba loop (the optional ``fast``
    dependency), ``reference`` in numpy, ``auto`` compiled when numba imports. Both do the
    same IEEE operations in the same order (a running sum, its windowed difference, the
    product, root and quotient per sample), so they return the same estimates bit for bit.

    Returns
    -------
    ndarray
        Same length as `u`.
    """
    uu = np.nan_to_num(np.asarray(u, dtype=float))
    dy = np.nan_to_num(derivative(np.asarray(y, dtype=float), rate_hz, "backward", "pair"))
    n = uu.size
    w = max(2, round(window_s * rate_hz))
    lmax = max(1, round(max_lag_s * rate_hz))
    out = np.full(n, np.nan)
    if n < w + lmax:
        return out

    def windows(x: np.ndarray) -> np.ndarray:
        """Sums of x over the windows of w samples ending at each sample (w-1 .. end)."""
        c = np.cumsum(x)
        out = c[w - 1 :].copy()
        out[1:] -= c[: c.size - w]
        return out

    ey = windows(dy * dy)  # windows ending at k = w-1 .. n-1
    eu = windows(uu * uu)
    best, arg = _best_lags(uu, dy, eu, ey, w, lmax, method)
    est = arg / rate_hz
    est[~np.isfinite(best)] = np.nan
    out[w - 1 :] = est
    out[: w - 1 + lmax] = np.nan  # the first windows reach before the record
    return out


def _best_lags_reference(
    uu: np.ndarray, dy: np.ndarray, eu: np.ndarray, ey: np.ndarray, w: int, lmax: int
) -> tuple[np.ndarray, np.ndarray]:
    """Best correlation and its lag per window, one numpy pass per lag."""
    n = uu.size
    m = n - w + 1
    best = np.full(m, -np.inf)
    arg = np.zeros(m)
    # One windows() per lag, in buffers allocated once
    prod, csum = np.empty(n), np.empty(n)
    num, den, corr = np.empty(m), np.empty(m), np.empty(m)
    pos, better = np.empty(m, bool), np.empty(m, bool)
    for lag in range(lmax + 1):
        # windows ending at k >= w - 1 + lag lie after u's start once delayed by `lag`
        k, j = n - lag, m - lag
        c = np.cumsum(np.multiply(uu[:k], dy[lag:], out=prod[:k]), out=csum[:k])
        nm = num[:j]  # windows(uu[: n - lag] * dy[lag:]), ending at k = w-1+lag .. n-1
        nm[0] = c[w - 1]
        np.subtract(c[w:k], c[: k - w], out=nm[1:])
        dn = np.sqrt(np.multiply(eu[:j], ey[lag:], out=den[:j]), out=den[:j])
        cr = corr[:j]
        cr.fill(-np.inf)
        np.divide(nm, dn, out=cr, where=np.greater(dn, 0, out=pos[:j]))
        tail = best[lag:]
        bt = np.greater(cr, tail, out=better[:j])
        np.copyto(tail, cr, where=bt)
        np.copyto(arg[lag:], lag, where=bt)
    return best, arg


def _best_lags_loop(
    uu: np.ndarray,
    dy: np.ndarray,
    eu: np.ndarray,
    ey: np.ndarray,
    w: int,
    lmax: int,
    best: np.ndarray,
    arg: np.ndarray,
    csum: np.ndarray,
) -> None:
    """`_best_lags_reference` as plain loops, for numba (the same operations, in order)."""
    n = uu.size
    m = n - w + 1
    for lag in range(lmax + 1):
        k, j = n - lag, m - lag
        s = 0.0
        for i in range(k):  # np.cumsum adds in sequence, as this does
            s += uu[i] * dy[i + lag]
            csum[i] = s
        # Branch-free selects, so that LLVM vectorises the loop; dn > 0 fails for NaN too
        b0 = best[lag]
        nm = csum[w - 1]
        dn = math.sqrt(eu[0] * ey[lag])
        cr = nm / dn if dn > 0 else -math.inf
        if cr > b0:
            best[lag] = cr
            arg[lag] = lag
        for i in range(1, j):
            nm = csum[w - 1 + i] - csum[i - 1]
            dn = math.sqrt(eu[i] * ey[lag + i])
            q = nm / dn
            cr = q if dn > 0 else -math.inf
            b = best[lag + i]
            better = cr > b
            best[lag + i] = cr if better else b
            arg[lag + i] = lag if better else arg[lag + i]


@cache
def _compiled_best_lags() -> Callable[..., Any] | None:
    """The numba-compiled lag loop, or None without numba (compiled once, cached on disk)."""
    return compile_loop(_best_lags_loop)


def prepare_kernels(models: Sequence[DetectionModel]) -> None:
    """Load the compiled lag search now when a model uses ``lag_uy`` (without numba: nothing).

    Why: loading numba and its cached machine code takes about 1.5 s per process; done
    before the analysis forks its workers, they inherit it instead of each paying it.
    """
    if any("lag_uy" in m.signals for m in models):
        _compiled_best_lags()


def _best_lags(
    uu: np.ndarray,
    dy: np.ndarray,
    eu: np.ndarray,
    ey: np.ndarray,
    w: int,
    lmax: int,
    method: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Best normalised cross-correlation per window and the lag [ticks] that gives it."""
    loop = choose_loop(method, _compiled_best_lags)
    if loop is None:
        return _best_lags_reference(uu, dy, eu, ey, w, lmax)
    m = uu.size - w + 1
    best = np.full(m, -np.inf)
    arg = np.zeros(m)
    loop(uu, dy, eu, ey, w, lmax, best, arg, np.empty(uu.size))
    return best, arg


@dataclass(frozen=True)
class RunSignals:
    """The signals of one run that the models use, with their steady-state statistics.

    Attributes
    ----------
    t : ndarray
    values : dict
        Signal -> samples.
    sigma : dict
        Signal -> steady-state standard deviation.
    centre : dict
        Signal -> the value its threshold is taken about (0, or the steady-state mean).
    """

    t: np.ndarray
    values: dict[str, np.ndarray]
    sigma: dict[str, float]
    centre: dict[str, float]

    def ratio(self, name: str, n_sigma: float) -> np.ndarray:
        """``|x - c| / (n sigma)``, NaN samples as 0 (they never trigger)."""
        x = np.abs(self.values[name] - self.centre[name]) / (n_sigma * self.sigma[name])
        return np.nan_to_num(x, nan=0.0, posinf=0.0)


def run_signals(
    t: np.ndarray,
    data: Mapping[str, np.ndarray],
    names: Sequence[str],
    *,
    rate_hz: float,
    definitions: Definitions,
    window: tuple[float, float],
    de: np.ndarray | None = None,
) -> RunSignals:
    """Compute the named signals of a run and their steady-state sigma and centre.

    Parameters
    ----------
    t : ndarray
        Measurement-clock time.
    data : mapping
        The record's datasets (``e``, and ``u``, ``y``, ``ft`` as the signals need).
    names : sequence of str
        Signals of `MODEL_SIGNALS`.
    rate_hz : float
    definitions : Definitions
        de/dt method, low-pass cut-off, lag window.
    window : tuple of float
        The steady-state window (the one of e and de/dt).
    de : ndarray, optional
        de/dt if already computed.
    """
    d = definitions
    steady = window_mask(t, *window)
    values: dict[str, np.ndarray] = {}

    def raw(ds: str) -> np.ndarray:
        x = np.asarray(data[ds], dtype=float)
        if x.size != t.size:
            raise ValueError(f"dataset {ds} has {x.size} samples, t has {t.size}")
        return x

    for name in names:
        if name not in MODEL_SIGNALS:
            raise ValueError(f"unknown signal {name!r}")
        if name == "e":
            values[name] = raw(Col.E)
        elif name == "de":
            values[name] = (
                de if de is not None else derivative(raw(Col.E), rate_hz, d.de_method, d.de_first)
            )
        elif name in ("u", "y"):
            values[name] = raw(Col.U if name == "u" else Col.Y)
        elif name in ("du", "dy"):
            values[name] = derivative(
                raw(Col.U if name == "du" else Col.Y), rate_hz, d.de_method, d.de_first
            )
        elif name == "ft_minus_y":
            values[name] = raw(Col.FT) - raw(Col.Y)
        elif name == "e_lp":
            values[name] = lowpass(raw(Col.E), d.e_lowpass_hz, rate_hz)
        else:  # lag_uy
            values[name] = lag_estimate(
                raw(Col.U), raw(Col.Y), rate_hz, d.lag_window_s, d.lag_max_s
            )
    sig = {k: sigma(v, steady, d.sigma_ddof) for k, v in values.items()}
    centre = {k: 0.0 for k in values}
    if "lag_uy" in values:
        v = values["lag_uy"][steady]
        v = v[np.isfinite(v)]
        centre["lag_uy"] = float(v.mean()) if v.size else math.nan
    return RunSignals(t=np.asarray(t, dtype=float), values=values, sigma=sig, centre=centre)


def combine_either(categories: Sequence[str]) -> str:
    """Category of the ``either`` rule from its signals' categories.

    Correct when one signal is (``TP`` wins over ``TN``, which cannot both occur in one
    run); all wrong: their shared false category, or ``FN/P`` when some say FP and others FN.
    """
    for c in categories:
        if c not in CATEGORIES:
            raise ValueError(f"model category must be one of {CATEGORIES}, got {c!r}")
    if "TP" in categories:
        return "TP"
    if "TN" in categories:
        return "TN"
    return categories[0] if len(set(categories)) == 1 else FN_P


@dataclass(frozen=True)
class ModelResult:
    """A model's trigger time (NaN: none) and category on one run."""

    trigger_t: float
    category: str
    signal_t: tuple[float, ...]


def evaluate_model(
    model: DetectionModel,
    sig: RunSignals,
    *,
    G: float,
    t_roi_start: float,
    roi: tuple[float, float] | None,
    scan_start_s: float,
) -> ModelResult:
    """Apply one model to one run's signals.

    Returns
    -------
    ModelResult
        The trigger and category; ``signal_t`` are the signals' own first crossings.
    """
    t = sig.t
    times = tuple(
        first_crossing(t, sig.values[s] - sig.centre[s], n * sig.sigma[s], scan_start_s)
        for s, n in zip(model.signals, model.n_sigma, strict=True)
    )
    if model.rule == "either":
        cats = [model_category(G, v, t_roi_start, roi) for v in times]
        cat = combine_either(cats)
        if cat in ("TP", "TN"):
            finite = [v for v, c in zip(times, cats, strict=True) if c == cat and math.isfinite(v)]
            trig = min(finite) if finite else math.nan
        else:
            trig = float(np.fmin.reduce(np.asarray(times))) if times else math.nan
        return ModelResult(trig, cat, times)
    if model.rule == "earlier":
        trig = float(np.fmin.reduce(np.asarray(times)))
    elif model.rule == "later":
        trig = float(np.max(np.asarray(times)))  # NaN unless every signal crossed
    elif model.rule == "weighted":
        w = model.weights_for(G)
        score = np.zeros(t.shape)
        for wi, s, n in zip(w, model.signals, model.n_sigma, strict=True):
            if wi and math.isfinite(sig.sigma[s]) and sig.sigma[s] > 0:
                score += wi * sig.ratio(s, n)
        trig = first_crossing(t, score, 1.0, scan_start_s)
    else:
        raise ValueError(f"unknown rule {model.rule!r}")
    return ModelResult(trig, model_category(G, trig, t_roi_start, roi), times)
