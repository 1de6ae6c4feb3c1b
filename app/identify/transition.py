"""The pilot's levels before and after the change: one prediction-error fit over the run.

The sliding windows of `app.identify.timevarying` give the time course of ``K_p(t)``; their
levels after the change rest on the few seconds between the change and the run's end, with
``tau_e, w_nm, zeta_nm`` held at the steady part's estimate. After the change (DYN2's pilot,
``tau_L`` near 1 s) ``K_p`` is the small real part of a nearly imaginary ``H_p``, so an error
of the fixed delay moves it by ``K_e w^2 d tau``; that error, not the data, made most of the
after-level's spread (27 % sd at VAF 80 % against a Cramer-Rao bound of 13-15 %,
docs/identify_tv.md).

Here the whole measurement is fitted at once, the way the seed describes the adaptation
(Appendix A: the pilot's gains follow a sigmoid, the neuromuscular system stays):

``u(t) = K_p(t) x_d(t) + K_e(t) x_d'(t) + v(t)``,
``K(t) = K_before + (K_after - K_before) / (1 + exp(-r (t - c)))``,

``x_d, x_d'`` the measured error through the neuromuscular filter and its derivative,
delayed by ``tau_e`` (the regressors of the steady fit). The nine parameters -- four levels,
the pilot's own centre ``c`` and rate ``r``, and ``tau_e, w_nm, zeta_nm`` shared by both
regimes -- are fitted together, so the delay is pinned by the 30 s before the change *and*
by the lead-dominated part after it. The seed's Verbal Adjustment Rules (Table 1) give
DYN2 a longer delay than DYN1 (0.323 against 0.183 s), so a second model lets the delay move
on the gains' sigmoid too (``tau_e before, after``: ten parameters); BIC chooses between the
two (one parameter more costs ``ln N``, about 8.5: a constant delay stays shared unless the
data clearly say otherwise, and keeps the smaller variance of ``K_p`` after).

The remnant ``v`` is coloured (and fed back through the loop), so the fit is a
prediction-error one with an autoregressive noise model (the direct approach of closed-loop
identification, consistent and efficient when the noise model is right): residuals are
whitened by ``A(q)``, whose order is chosen by BIC (0-12) on the residuals of an unwhitened
search, then the search is repeated twice with the whitening re-estimated (the moving-delay
and the constant model start from the shared model's whitening, one search less). The four
levels enter linearly and are projected out (variable projection), so the nonlinear search
is over five (six) parameters.

Whether the pilot changed at all is decided by BIC between the better of these and the
constant pilot (``K_p, K_e, tau_e, w_nm, zeta_nm``), not by a test at one ``c``: the centre is
searched, and a 2-se test at the best centre would find changes in noise. Each of the three
models gets its own noise model (order by BIC), so the comparison is between likelihoods of
system and noise together. Standard errors: Gauss-Newton, ``s^2 (J^T J)^+`` of the whitened residuals (their
autocorrelation is removed by the whitening, so no Newey-West correction is needed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from app.dynamics.sigmoid import sigmoid_weight
from app.identify.fit import _filter_coeffs

__all__ = ["TransitionFit", "TransitionOptions", "ar_whitener", "fit_transition"]

#: linear parameters (projected out)
_LIN = ("Kp_before", "Kp_after", "Ke_before", "Ke_after")


@dataclass(frozen=True)
class TransitionOptions:
    """Options of `fit_transition`.

    Attributes
    ----------
    start_s : float
        First sample of the fit [s] (measurement clock; the run-in only feeds the filters).
    min_centre_s : float
        Lowest allowed centre of the pilot's sigmoid [s] (the steady part's end).
    rate_bounds : tuple of float
        Allowed rates of the pilot's sigmoid [1/s].
    max_ar_order : int
        Highest order of the remnant's autoregressive model (BIC chooses 0..this).
    passes : int
        Fits after the first, each with the whitening re-estimated from the last residuals.
    tau_e_bounds, w_nm_bounds, zeta_bounds : tuple of float
        Bounds of the shared parameters.
    """

    start_s: float = 0.0
    min_centre_s: float = 30.0
    rate_bounds: tuple[float, float] = (0.1, 200.0)
    max_ar_order: int = 12
    passes: int = 2
    tau_e_bounds: tuple[float, float] = (0.05, 0.6)
    w_nm_bounds: tuple[float, float] = (3.0, 40.0)
    zeta_bounds: tuple[float, float] = (0.05, 1.5)


@dataclass(frozen=True)
class TransitionFit:
    """Result of `fit_transition`.

    Attributes
    ----------
    ok : bool
    message : str
    params : dict of str to float
        ``Kp_before, Kp_after, Ke_before, Ke_after, centre_s, rate_per_s, tau_e_before_s,
        tau_e_after_s, w_nm_rad_s, zeta_nm`` (the two delays equal unless ``delay_changes``).
    se : dict of str to float
        Their standard errors (``rate_per_s`` by the delta method from ``ln_rate``).
    ar_order : int
        Order of the remnant model chosen by BIC.
    bic_change, bic_constant : float
        BIC of the sigmoid pilot and of the constant pilot (same whitening).
    changed : bool
        The sigmoid pilot has the lower BIC.
    delay_changes : bool
        BIC prefers the pilot whose delay moves on the gains' sigmoid to the one whose delay
        stays.
    constant : dict of str to float
        ``K_p, K_e, tau_e_s, w_nm_rad_s, zeta_nm`` of the constant pilot, and
        ``K_p_se, K_e_se, tau_e_s_se``.
    """

    ok: bool
    message: str = ""
    params: dict[str, float] = field(default_factory=dict)
    se: dict[str, float] = field(default_factory=dict)
    ar_order: int = 0
    bic_change: float = math.nan
    bic_constant: float = math.nan
    changed: bool = False
    delay_changes: bool = False
    constant: dict[str, float] = field(default_factory=dict)


def ar_whitener(r: np.ndarray, max_order: int) -> np.ndarray:
    """``A(q)`` of the autoregressive model of ``r`` whose order minimises BIC.

    Least squares on the lagged samples; every order is compared on the same samples (the
    last ``n - max_order``), so the BIC values are comparable.

    Returns
    -------
    ndarray
        ``[1, -a_1, ..., -a_p]`` for ``scipy.signal.lfilter(A, [1], x)``.
    """
    r = np.asarray(r, dtype=float)
    n = r.size - max_order
    y = r[max_order:]
    lags = np.column_stack([r[max_order - k - 1 : r.size - k - 1] for k in range(max_order)])
    best = (n * math.log(float(y @ y) / n), np.array([1.0]))
    for p in range(1, max_order + 1):
        X = lags[:, :p]
        a, *_ = np.linalg.lstsq(X, y, rcond=None)
        res = y - X @ a
        bic = n * math.log(float(res @ res) / n) + p * math.log(n)
        if bic < best[0]:
            best = (bic, np.concatenate(([1.0], -a)))
    return best[1]


class _Problem:
    """The regressors of one record and the whitened least squares over them.

    ``kind``: ``"constant"`` (``x = tau, w, z``), ``"shared"`` (``c, ln r, tau, w, z``: the
    gains change, the delay not) or ``"delay"`` (``c, ln r, tau_before, tau_after, w, z``:
    the delay moves on the gains' sigmoid too).
    """

    def __init__(self, t: np.ndarray, e: np.ndarray, u: np.ndarray, start_s: float) -> None:
        self.t = t
        self.dt = float(np.median(np.diff(t)))
        self.e = np.nan_to_num(e)
        self.u = u
        self.m = (t >= start_s) & np.isfinite(u) & np.isfinite(e)
        self.tm = t[self.m]
        self.A = np.array([1.0])
        self._nms: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}

    def _filtered(self, w: float, z: float) -> tuple[np.ndarray, np.ndarray]:
        # the search and its finite differences come back to a few (w, z) again and again
        key = (w, z)
        if key not in self._nms:
            if len(self._nms) >= 32:
                self._nms.clear()
            num, den = _filter_coeffs(w, z, self.dt)
            self._nms[key] = (lfilter(num[0], den, self.e), lfilter(num[1], den, self.e))
        return self._nms[key]

    def design(self, x: np.ndarray, kind: str) -> np.ndarray:
        if kind == "constant":
            tau, w, z = x
            s = np.zeros_like(self.tm)
            tau_t = np.full_like(self.tm, tau)
        else:
            c, lr, *taus, w, z = x
            s = sigmoid_weight(self.tm, math.exp(lr), c)
            tau_t = taus[0] + (taus[-1] - taus[0]) * s
        x1, x2 = self._filtered(w, z)
        r1 = np.interp(self.tm - tau_t, self.t, x1, left=0.0)
        r2 = np.interp(self.tm - tau_t, self.t, x2, left=0.0)
        if kind == "constant":
            return np.column_stack((r1, r2))
        return np.column_stack(((1 - s) * r1, s * r1, (1 - s) * r2, s * r2))

    def white(self, v: np.ndarray) -> np.ndarray:
        """``A(q) v`` from the ``p``-th sample on (the FIR by shifted sums, columns at once)."""
        p = self.A.size - 1
        n = v.shape[0]
        out = self.A[0] * v[p:]
        for k in range(1, p + 1):
            out = out + self.A[k] * v[p - k : n - k]
        return out

    def solve(self, x: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """Whitened residual and the projected-out linear parameters."""
        X = self.white(self.design(x, kind))
        y = self.white(self.u[self.m])
        try:
            # normal equations: 2-4 well-scaled columns, ten times faster than an SVD
            beta = np.linalg.solve(X.T @ X, X.T @ y)
        except np.linalg.LinAlgError:
            beta = np.linalg.lstsq(X, y, rcond=None)[0]
        return y - X @ beta, beta

    def raw_residual(self, x: np.ndarray, kind: str) -> np.ndarray:
        return self.u[self.m] - self.design(x, kind) @ self.solve(x, kind)[1]


def _search(
    prob: _Problem, x0: np.ndarray, lb: np.ndarray, ub: np.ndarray, kind: str
) -> np.ndarray:
    sol = least_squares(
        lambda x: prob.solve(x, kind)[0], np.clip(x0, lb, ub), bounds=(lb, ub), x_scale="jac"
    )
    return sol.x


def _covariance(prob: _Problem, x: np.ndarray, beta: np.ndarray, kind: str) -> np.ndarray:
    """``s^2 (J^T J)^+`` over (linear, nonlinear) parameters of the whitened residual."""
    res, _ = prob.solve(x, kind)
    cols = [-prob.white(prob.design(x, kind))[:, i] for i in range(beta.size)]
    y = prob.white(prob.u[prob.m])
    for i in range(x.size):
        h = 1e-6 * max(abs(x[i]), 1e-2)
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        fp = y - prob.white(prob.design(xp, kind)) @ beta
        fm = y - prob.white(prob.design(xm, kind)) @ beta
        cols.append((fp - fm) / (2 * h))
    J = np.column_stack(cols)
    s2 = float(res @ res) / max(res.size - J.shape[1], 1)
    return s2 * np.linalg.pinv(J.T @ J)


@dataclass(frozen=True)
class _Model:
    kind: str
    x: np.ndarray
    beta: np.ndarray
    A: np.ndarray
    cov: np.ndarray
    bic: float


def _fit_model(
    prob: _Problem,
    kind: str,
    x0: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    opt: TransitionOptions,
    A0: np.ndarray | None = None,
) -> _Model:
    """One model with its own noise model.

    Without ``A0``: an unwhitened search, then ``passes`` whitened ones, each with ``A``
    re-estimated. With ``A0`` (another model's whitening): a search with it, then
    ``passes - 1`` more.
    """
    prob.A = np.array([1.0]) if A0 is None else A0
    x = _search(prob, x0, lb, ub, kind)
    for _ in range(opt.passes if A0 is None else opt.passes - 1):
        prob.A = ar_whitener(prob.raw_residual(x, kind), opt.max_ar_order)
        x = _search(prob, x, lb, ub, kind)
    res, beta = prob.solve(x, kind)
    cov = _covariance(prob, x, beta, kind)
    k = x.size + beta.size + prob.A.size - 1
    return _Model(kind, x, beta, prob.A, cov, _bic(res, k))


def _bic(res: np.ndarray, k: int) -> float:
    n = res.size
    return n * math.log(float(res @ res) / n) + k * math.log(n)


def fit_transition(
    t: np.ndarray,
    e: np.ndarray,
    u: np.ndarray,
    start: tuple[float, float, float, float, float],
    centre_s: float,
    rate_per_s: float,
    options: TransitionOptions | None = None,
) -> TransitionFit:
    """Fit the sigmoid pilot (and the constant one) to one record.

    Parameters
    ----------
    t, e, u : ndarray
        The record's clock [s], error [deg] and stick [deg], run-in included (it feeds the
        filters; the fit starts at ``options.start_s``).
    start : tuple of float
        Starting ``(K_p, K_e, tau_e, w_nm, zeta_nm)``: the steady part's fit.
    centre_s, rate_per_s : float
        Starting centre and rate of the pilot's sigmoid (the sliding windows' sigmoid, or the
        CE's); clipped to the bounds.
    options : TransitionOptions, optional

    Returns
    -------
    TransitionFit
        ``ok = False`` (and why) when the samples are too few or the fit fails numerically.
    """
    opt = options or TransitionOptions()
    t = np.asarray(t, dtype=float)
    prob = _Problem(t, np.asarray(e, dtype=float), np.asarray(u, dtype=float), opt.start_s)
    n = int(prob.m.sum())
    if n < 20 * (opt.max_ar_order + 10):
        return TransitionFit(False, f"{n} samples from {opt.start_s:g} s: too few to fit")
    t_last = float(prob.tm[-1])
    if t_last - opt.min_centre_s < 2.0:
        return TransitionFit(False, f"the run ends at {t_last:.2f} s, no room after the change")
    _, _, tau0, w0, z0 = (float(v) for v in start)
    lo_r, hi_r = opt.rate_bounds
    tlo, thi = opt.tau_e_bounds
    wz_lo = [opt.w_nm_bounds[0], opt.zeta_bounds[0]]
    wz_hi = [opt.w_nm_bounds[1], opt.zeta_bounds[1]]
    cr_lo = [opt.min_centre_s, math.log(lo_r)]
    cr_hi = [t_last - 1.0, math.log(hi_r)]
    c0 = centre_s if math.isfinite(centre_s) else 0.5 * (opt.min_centre_s + t_last)
    r0 = rate_per_s if math.isfinite(rate_per_s) and rate_per_s > 0 else 1.0
    cr0 = [c0, math.log(min(max(r0, lo_r), hi_r))]
    try:
        with np.errstate(all="ignore"):
            shared = _fit_model(prob, "shared", np.array([*cr0, tau0, w0, z0]),
                                np.array([*cr_lo, tlo, *wz_lo]), np.array([*cr_hi, thi, *wz_hi]),
                                opt)  # fmt: skip
            xs = shared.x
            delay = _fit_model(prob, "delay", np.array([*xs[:3], xs[2], *xs[3:]]),
                               np.array([*cr_lo, tlo, tlo, *wz_lo]),
                               np.array([*cr_hi, thi, thi, *wz_hi]), opt, shared.A)  # fmt: skip
            const = _fit_model(prob, "constant", np.array([tau0, w0, z0]),
                               np.array([tlo, *wz_lo]), np.array([thi, *wz_hi]), opt,
                               shared.A)  # fmt: skip
    except (ValueError, np.linalg.LinAlgError) as exc:
        return TransitionFit(False, f"the transition fit failed: {exc}")
    best = delay if delay.bic < shared.bic else shared
    if not (np.all(np.isfinite(best.beta)) and np.all(np.isfinite(best.x))):
        return TransitionFit(False, "the transition fit did not converge to finite values")
    sd = np.sqrt(np.clip(np.diag(best.cov), 0.0, None))
    x, beta = best.x, best.beta
    rate = math.exp(float(x[1]))
    params = dict(zip(_LIN, (float(b) for b in beta), strict=True))
    se = dict(zip(_LIN, (float(v) for v in sd[:4]), strict=True))
    params.update(centre_s=float(x[0]), rate_per_s=rate)
    se.update(centre_s=float(sd[4]), rate_per_s=rate * float(sd[5]))
    taus = (2, 2) if best.kind == "shared" else (2, 3)
    for name, i in zip(("tau_e_before_s", "tau_e_after_s"), taus, strict=True):
        params[name] = float(x[i])
        se[name] = float(sd[4 + i])
    params.update(w_nm_rad_s=float(x[-2]), zeta_nm=float(x[-1]))
    se.update(w_nm_rad_s=float(sd[-2]), zeta_nm=float(sd[-1]))
    csd = np.sqrt(np.clip(np.diag(const.cov), 0.0, None))
    constant = {
        "K_p": float(const.beta[0]),
        "K_e": float(const.beta[1]),
        "tau_e_s": float(const.x[0]),
        "w_nm_rad_s": float(const.x[1]),
        "zeta_nm": float(const.x[2]),
        "K_p_se": float(csd[0]),
        "K_e_se": float(csd[1]),
        "tau_e_s_se": float(csd[2]),
    }
    return TransitionFit(
        ok=True,
        params=params,
        se=se,
        ar_order=best.A.size - 1,
        bic_change=best.bic,
        bic_constant=const.bic,
        changed=best.bic < const.bic,
        delay_changes=best.kind == "delay",
        constant=constant,
    )
