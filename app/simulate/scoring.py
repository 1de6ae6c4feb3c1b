"""Detection models of ``app.analysis.models`` scored on the study's per-case reductions.

Every signal of a case is reduced to three maxima of ``|x| / sigma`` (``app.simulate.chunk``):
before the ROI, inside it and over the whole scan. At thresholds ``n_i`` each signal then has
three facts per case: it crossed before the ROI (``P``), by the end of the ROI (``W``), at all
(``A``). The rules of ``app.analysis.models`` combine them exactly:

- ``earlier`` triggers at the earliest first crossing: ``P = any P_i``, ``W = any W_i``,
  ``A = any A_i``;
- ``later`` at the last of the first crossings, only once all have crossed:
  ``P = all P_i``, ``W = all W_i``, ``A = all A_i``;
- ``weighted``: the chunk reduces the model's score ``sum_i w_i |x_i| / (n_i sigma_i)``,
  which crosses ``s`` where the model at thresholds ``s n_i`` triggers;
- ``either``: each signal is categorised alone and the run is correct when one of them is
  (``app.analysis.models.combine_either``).

The category of one trigger (``P``, ``W``, ``A``) follows the kind of case:

- a ROI of reduced stability (``has_roi`` and not ``roi_gain``): ``P`` -> FP, else ``W`` ->
  TP, else FN (``app.simulate.reduce``);
- a ROI of increased stability (``roi_gain``, DYN21-like studies): ``W`` -> FP (a trigger
  before or inside it is a false alarm: the loop became more stable), none -> TP, the
  thesis's "TP for no-trigger conditions" (docs/studies.md);
- no ROI: the study's ``tn_rule`` (``exclude``, ``dyn1``, ``fn``, ``mixed``).

The sweep of Table 5 scales all of a model's thresholds together so that its first
signal's runs over ``n_grid`` (``n_i(k) = n_grid[k] n_i / n_1``); for a one-signal model that
is the seed's sweep, and its Table 5 is the seed's row for that signal (``trigger_n`` is the
first signal's threshold).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from app.analysis.models import DetectionModel
from app.simulate.reduce import accuracy_of_categories

__all__ = [
    "MODEL_CATEGORY_CODES",
    "model_categories",
    "model_table5",
    "rate_for_transition_time",
    "transition_time_s",
]

#: category codes; 4 is the ``either`` rule's ``FN/P`` (signals wrong in different ways)
MODEL_CATEGORY_CODES: dict[int, str] = {
    0: "TP",
    1: "TN",
    2: "FP",
    3: "FN",
    4: "FN/P",
    -1: "excluded",
}

#: 5 % -> 95 % of a sigmoid takes ``ln(19) * 2 / G`` seconds (the seed's T_tr)
_TR_FACTOR = 2.0 * math.log(19.0)

# int8 scalars, so that np.where builds int8 arrays, not int64 ones 8 times the size
_I8: dict[int, np.int8] = {c: np.int8(c) for c in MODEL_CATEGORY_CODES}


def transition_time_s(G: float) -> float:
    """The seed's transition time ``T_tr`` [s] (5 % to 95 % of the sigmoid) of rate ``G``."""
    return _TR_FACTOR / G


def rate_for_transition_time(T: float) -> float:
    """The rate ``G`` [1/s] whose ``T_tr`` is ``T`` seconds."""
    return _TR_FACTOR / T


def _facts(
    cols: Mapping[str, np.ndarray], key: str, thr: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(P, W, A)`` of the reductions ``key`` at thresholds ``thr`` (cases, K)."""
    t = np.asarray(thr, dtype=float)[None, :]
    pre = np.asarray(cols[f"{key}_pre_max"])[:, None] > t
    roi = np.asarray(cols[f"{key}_roi_max"])[:, None] > t
    allm = np.asarray(cols[f"{key}_all_max"])[:, None] > t
    return pre, pre | roi, allm


def _category(
    cols: Mapping[str, np.ndarray],
    facts: tuple[np.ndarray, np.ndarray, np.ndarray],
    tn_rule: str,
) -> np.ndarray:
    P, W, A = facts
    has = np.asarray(cols["has_roi"], dtype=bool)[:, None]
    gain = (
        np.asarray(cols["roi_gain"], dtype=bool)[:, None]
        if "roi_gain" in cols
        else np.zeros_like(has)
    )
    loss = np.where(P, _I8[2], np.where(W, _I8[0], _I8[3]))
    rise = np.where(W, _I8[2], _I8[0])
    if tn_rule == "dyn1":
        without = np.where(A, _I8[2], _I8[1])
    elif tn_rule == "fn":
        without = np.where(A, _I8[2], _I8[3])
    elif tn_rule == "exclude":
        without = np.full(A.shape, _I8[-1])
    elif tn_rule == "mixed":
        same_time = (np.asarray(cols["dM"], dtype=float) == 0.0)[:, None]
        without = np.where(same_time, _I8[-1], np.where(A, _I8[2], _I8[1]))
    else:
        raise ValueError(f"unknown tn_rule {tn_rule!r}")
    return np.where(has, np.where(gain, rise, loss), without).astype(np.int8, copy=False)


def model_categories(
    cols: Mapping[str, np.ndarray], model: DetectionModel, first_n: np.ndarray, tn_rule: str
) -> np.ndarray:
    """Category codes (``MODEL_CATEGORY_CODES``) of every case at each threshold of a sweep.

    Parameters
    ----------
    cols : mapping
        The study's per-case columns (``cases.parquet``).
    model : DetectionModel
    first_n : ndarray, shape (K,)
        Thresholds of the model's first signal; the others keep their ratio to it
        (``n_i = first_n * model.n_sigma[i] / model.n_sigma[0]``), so the first signal's
        thresholds are exactly ``first_n`` (a one-signal model is the seed's sweep, bit for
        bit). ``[model.n_sigma[0]]``: the model as defined.
    tn_rule : str

    Returns
    -------
    ndarray of int8, shape (cases, K)
    """
    t1 = np.asarray(first_n, dtype=float)
    n = np.asarray(model.n_sigma, dtype=float)
    if model.rule == "weighted":
        return _category(cols, _facts(cols, f"w_{model.name}", t1 / n[0]), tn_rule)
    per = [_facts(cols, sig, (n[i] / n[0]) * t1) for i, sig in enumerate(model.signals)]
    if model.rule == "either":
        cats = np.stack([_category(cols, f, tn_rule) for f in per])
        correct = (cats == 0) | (cats == 1)
        first = cats[0]
        same = np.all(cats == first[None], axis=0)
        wrong = np.where(same, first, 4)
        # TP and TN never both occur in one case (they need different kinds of case)
        right = np.where(np.any(cats == 0, axis=0), _I8[0], _I8[1])
        return np.where(np.any(correct, axis=0), right, wrong).astype(np.int8)
    if model.rule not in ("earlier", "later"):
        raise ValueError(f"unknown rule {model.rule!r}")
    combine = np.any if model.rule == "earlier" else np.all
    facts = tuple(combine(np.stack([f[j] for f in per]), axis=0) for j in range(3))
    return _category(cols, (facts[0], facts[1], facts[2]), tn_rule)


def _g_of(cols: Mapping[str, np.ndarray], ids: np.ndarray) -> np.ndarray:
    fc = np.asarray(cols["fcase_id"], dtype=np.int64)
    order = np.argsort(fc, kind="stable")
    first = np.searchsorted(fc[order], ids)
    return np.asarray(cols["G_ce"], dtype=float)[order][first]


def model_table5(
    cols: Mapping[str, np.ndarray],
    model: DetectionModel,
    n_grid: np.ndarray,
    tn_rule: str,
    g_values: tuple[float, ...],
) -> list[dict[str, float | str]]:
    """Table 5 of one model: per G_CE the mean of each f-case's best accuracy and its n.

    Also ``accuracy_fixed_pct``: the mean over the f-cases of their accuracy at the model's
    own thresholds (no sweep), and ``T_tr_s``.

    Returns
    -------
    list of dict
        ``model, G_ce, T_tr_s, accuracy_pct, trigger_n, accuracy_fixed_pct, n_fcases``.
    """
    grid = np.asarray(n_grid, dtype=float)
    own = np.asarray(model.n_sigma[:1], dtype=float)
    ids, acc = accuracy_of_categories(cols, model_categories(cols, model, grid, tn_rule))
    _, fixed = accuracy_of_categories(cols, model_categories(cols, model, own, tn_rule))
    g_of = _g_of(cols, ids)
    valid = ~np.all(np.isnan(acc), axis=1)
    filled = np.where(np.isnan(acc), -np.inf, acc)
    k = np.argmax(filled, axis=1)  # the first n reaching the maximum (MATLAB's max)
    best = np.where(valid, filled[np.arange(ids.size), k], np.nan)
    n_best = np.where(valid, grid[k], np.nan)
    rows: list[dict[str, float | str]] = []
    for g in g_values:
        sel = (g_of == g) & np.isfinite(best)
        fsel = (g_of == g) & np.isfinite(fixed[:, 0])
        rows.append(
            {
                "model": model.name,
                "G_ce": g,
                "T_tr_s": transition_time_s(g),
                "accuracy_pct": float(np.mean(best[sel])) if sel.any() else math.nan,
                "trigger_n": float(np.mean(n_best[sel])) if sel.any() else math.nan,
                "accuracy_fixed_pct": float(np.mean(fixed[fsel, 0])) if fsel.any() else math.nan,
                "n_fcases": int(sel.sum()),
            }
        )
    return rows
