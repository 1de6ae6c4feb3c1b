"""Threshold sweep, Table 5 and the best single thresholds from the per-case reductions.

Categories at threshold ``n`` (first crossing of ``|s| > n sigma`` from the start of the scan):

- a case with a ROI: ``pre_max > n`` -> FP (crossing before the ROI), else ``roi_max > n`` ->
  TP, else FN (no crossing in the ROI; a first crossing after it is also FN);
- a case without a ROI (its phase margin never reaches the limit before ``M_pilot``), by the
  study's ``tn_rule``: ``dyn1`` scores it as a DYN1 run (``all_max > n`` -> FP, else TN),
  ``exclude`` leaves it out, ``fn`` scores it FP or FN, ``mixed`` leaves out the dM = 0 cases
  (the pilot adapts with the CE, so they can never have a ROI) and scores the others as DYN1
  runs.

Table 5 (Section II.D.3): per frequency-domain case (400 time-domain cases) the accuracy at
each ``n``; its maximum and the first ``n`` reaching it (MATLAB's ``max`` returns the first
index); per ``G_CE`` the mean of both over the 60 frequency-domain cases. The best single
threshold per ``G_CE`` is the ``n`` with the highest mean accuracy over those cases.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

__all__ = [
    "SIGNALS",
    "Sweep",
    "accuracy_by_fcase",
    "accuracy_of_categories",
    "best_n",
    "categories",
    "fcase_best",
    "table5",
]

SIGNALS: tuple[str, ...] = ("e", "de")

CATEGORY_CODES: dict[int, str] = {0: "TP", 1: "TN", 2: "FP", 3: "FN", -1: "excluded"}

# int8 scalars, so that np.where builds int8 arrays, not int64 ones 8 times the size
_TP, _TN, _FP, _FN, _EXCLUDED = (np.int8(c) for c in (0, 1, 2, 3, -1))


def categories(
    cols: Mapping[str, np.ndarray], signal: str, n_grid: np.ndarray, tn_rule: str
) -> np.ndarray:
    """Category codes (``CATEGORY_CODES``) of every case at every threshold, shape (cases, n)."""
    n = np.asarray(n_grid, dtype=float)[None, :]
    pre = np.asarray(cols[f"{signal}_pre_max"])[:, None]
    roi = np.asarray(cols[f"{signal}_roi_max"])[:, None]
    allm = np.asarray(cols[f"{signal}_all_max"])[:, None]
    has = np.asarray(cols["has_roi"], dtype=bool)[:, None]
    with_roi = np.where(pre > n, _FP, np.where(roi > n, _TP, _FN))
    if tn_rule == "dyn1":
        without = np.where(allm > n, _FP, _TN)
    elif tn_rule == "fn":
        without = np.where(allm > n, _FP, _FN)
    elif tn_rule == "exclude":
        without = np.full(np.broadcast_shapes(allm.shape, n.shape), _EXCLUDED)
    elif tn_rule == "mixed":
        same_time = (np.asarray(cols["dM"], dtype=float) == 0.0)[:, None]
        without = np.where(same_time, _EXCLUDED, np.where(allm > n, _FP, _TN))
    else:
        raise ValueError(f"unknown tn_rule {tn_rule!r}")
    return np.where(has, with_roi, without).astype(np.int8, copy=False)


class _Groups:
    """The frequency-domain cases of a set of cases, as contiguous runs of rows."""

    def __init__(self, cols: Mapping[str, np.ndarray]) -> None:
        fc = np.asarray(cols["fcase_id"], dtype=np.int64)
        ids, inv = np.unique(fc, return_inverse=True)
        inv = np.asarray(inv).reshape(-1)
        #: row order that makes each f-case's rows contiguous (None: they already are)
        self.order: np.ndarray | None = None
        if inv.size and np.any(inv[1:] < inv[:-1]):
            self.order = np.argsort(inv, kind="stable")
            inv = inv[self.order]
        self.ids = ids
        self.starts = np.searchsorted(inv, np.arange(ids.size))

    def accuracy(self, cat: np.ndarray) -> np.ndarray:
        """Accuracy [%] per f-case (rows) and threshold (columns) of categories ``cat``."""
        if self.order is not None:
            cat = cat[self.order]
        # excluded (-1) is 255 as uint8: TP and TN are <= 1, every counted code <= 3.
        # Integer counts are exact, so the quotient is the same float whatever the order
        # of summation.
        codes = np.asarray(cat, dtype=np.int8).view(np.uint8)
        num = np.add.reduceat((codes <= 1).view(np.uint8), self.starts, axis=0, dtype=np.int32)
        den = np.add.reduceat((codes <= 3).view(np.uint8), self.starts, axis=0, dtype=np.int32)
        with np.errstate(invalid="ignore", divide="ignore"):
            return 100.0 * num.astype(float) / den.astype(float)


def accuracy_of_categories(
    cols: Mapping[str, np.ndarray], cat: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Accuracy [%] per frequency-domain case of categories ``cat`` (cases x thresholds):
    TP and TN count as correct, an excluded case (-1) not at all.

    Returns
    -------
    fcase_ids : ndarray, shape (F,)
    acc : ndarray, shape (F, n)
        nan for a frequency-domain case whose cases are all excluded.
    """
    groups = _Groups(cols)
    return groups.ids, groups.accuracy(cat)


class Sweep:
    """The threshold sweep of one set of cases: each (signal, no-ROI rule) computed once.

    The report asks for the same sweep several times (Table 5, the best single threshold,
    the figure, each no-ROI rule); this keeps each one's accuracy matrix.

    Parameters
    ----------
    cols : mapping of str to ndarray
        The per-case reductions (``cases.parquet``'s columns).
    n_grid : array_like
        The thresholds n.
    """

    def __init__(self, cols: Mapping[str, np.ndarray], n_grid: np.ndarray) -> None:
        self.cols = cols
        self.grid = np.asarray(n_grid, dtype=float)
        self._groups = _Groups(cols)
        self._acc: dict[tuple[str, str], np.ndarray] = {}
        fc = np.asarray(cols["fcase_id"], dtype=np.int64)
        order = np.argsort(fc, kind="stable")
        first = np.searchsorted(fc[order], self._groups.ids)
        #: G_CE of each frequency-domain case
        self.g_of = np.asarray(cols["G_ce"], dtype=float)[order][first]

    @property
    def fcase_ids(self) -> np.ndarray:
        """The frequency-domain cases, ascending (the rows of :meth:`accuracy`)."""
        return self._groups.ids

    def accuracy(self, signal: str, tn_rule: str) -> np.ndarray:
        """Accuracy [%] per frequency-domain case and threshold, shape (F, n)."""
        key = (signal, tn_rule)
        if key not in self._acc:
            cat = categories(self.cols, signal, self.grid, tn_rule)
            self._acc[key] = self._groups.accuracy(cat)
        return self._acc[key]

    def fcase_best(self, signal: str, tn_rule: str) -> dict[str, np.ndarray]:
        """Per frequency-domain case: ``G_ce``, highest accuracy and the first ``n`` reaching
        it."""
        acc = self.accuracy(signal, tn_rule)
        ids = self._groups.ids
        valid = ~np.all(np.isnan(acc), axis=1)
        filled = np.where(np.isnan(acc), -np.inf, acc)
        k = np.argmax(filled, axis=1)
        best = np.where(valid, filled[np.arange(ids.size), k], np.nan)
        n = np.where(valid, self.grid[k], np.nan)
        return {"fcase_id": ids, "G_ce": self.g_of, "accuracy_pct": best, "trigger_n": n}

    def table5(self, tn_rule: str, g_values: tuple[float, ...]) -> list[dict[str, float | str]]:
        """Rows ``signal, G_ce, accuracy_pct, trigger_n, n_fcases`` in the form of Table 5."""
        rows: list[dict[str, float | str]] = []
        for sig in SIGNALS:
            b = self.fcase_best(sig, tn_rule)
            for g in g_values:
                sel = (b["G_ce"] == g) & np.isfinite(b["accuracy_pct"])
                rows.append(
                    {
                        "signal": sig,
                        "G_ce": g,
                        "accuracy_pct": float(np.mean(b["accuracy_pct"][sel]))
                        if sel.any()
                        else np.nan,
                        "trigger_n": float(np.mean(b["trigger_n"][sel])) if sel.any() else np.nan,
                        "n_fcases": int(sel.sum()),
                    }
                )
        return rows

    def best_n(self, tn_rule: str, g_values: tuple[float, ...]) -> list[dict[str, float | str]]:
        """Rows ``signal, G_ce, n, accuracy_pct``: the single threshold of highest mean
        accuracy."""
        rows: list[dict[str, float | str]] = []
        for sig in SIGNALS:
            acc = self.accuracy(sig, tn_rule)
            for g in g_values:
                a = acc[self.g_of == g]
                if a.size == 0 or np.all(np.isnan(a)):
                    rows.append({"signal": sig, "G_ce": g, "n": np.nan, "accuracy_pct": np.nan})
                    continue
                mean = np.nanmean(a, axis=0)
                k = int(np.argmax(mean))
                rows.append(
                    {
                        "signal": sig,
                        "G_ce": g,
                        "n": float(self.grid[k]),
                        "accuracy_pct": float(mean[k]),
                    }
                )
        return rows


def accuracy_by_fcase(
    cols: Mapping[str, np.ndarray], signal: str, n_grid: np.ndarray, tn_rule: str
) -> tuple[np.ndarray, np.ndarray]:
    """Accuracy [%] per frequency-domain case and threshold (see :meth:`Sweep.accuracy`).

    Returns
    -------
    fcase_ids : ndarray, shape (F,)
    acc : ndarray, shape (F, n)
        nan for a frequency-domain case whose cases are all excluded.
    """
    sweep = Sweep(cols, n_grid)
    return sweep.fcase_ids, sweep.accuracy(signal, tn_rule)


def fcase_best(
    cols: Mapping[str, np.ndarray], signal: str, n_grid: np.ndarray, tn_rule: str
) -> dict[str, np.ndarray]:
    """Per frequency-domain case: ``G_ce``, highest accuracy and the first ``n`` reaching it."""
    return Sweep(cols, n_grid).fcase_best(signal, tn_rule)


def table5(
    cols: Mapping[str, np.ndarray], n_grid: np.ndarray, tn_rule: str, g_values: tuple[float, ...]
) -> list[dict[str, float | str]]:
    """Rows ``signal, G_ce, accuracy_pct, trigger_n, n_fcases`` in the form of Table 5."""
    return Sweep(cols, n_grid).table5(tn_rule, g_values)


def best_n(
    cols: Mapping[str, np.ndarray], n_grid: np.ndarray, tn_rule: str, g_values: tuple[float, ...]
) -> list[dict[str, float | str]]:
    """Rows ``signal, G_ce, n, accuracy_pct``: the single threshold of highest mean accuracy."""
    return Sweep(cols, n_grid).best_n(tn_rule, g_values)
