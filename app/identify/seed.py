"""The seed's identification results, to compare with (verified against the seed text).

Appendix E, "Pilot Model Parameters" (seed text line 1604): "The corresponding global mean
values (red horizontal line) of these parameters are found to be K_p = 2.96, tau_L = 0.20s,
tau_e = 0.24s, omega_nms = 12.37rad/s, zeta_nms = 0.36 and %VAF = 75.85% for the compensatory
display and K_p = 3.31, tau_L = 0.15s, tau_e = 0.23s, omega_nms = 12.24rad/s, zeta_nms = 0.28
and %VAF = 80.93% for the pursuit display."

Section IV.A (line 1243, Fig. 16): "The obtained average crossover frequency (omega_c) and phase
margin (phi_m) for all subjects per display type are shown in Figure 16 with a mean value of
2.73 rad/s and 64.19 deg for the compensatory display and 2.81 rad/s and 60.61 deg for the
pursuit display." (repeated in the Conclusion, line 1332).

Appendix E (line 1600): "The algorithm is iterated 100 times per run. [...] the algorithm stops
further iterations if the best fit surpasses a predefined minimum threshold (10^-6) for the
difference between the current and previous step's fits." Line 1602: "all runs were iterated
over with 2 sets of initial guesses". The initial guesses themselves are not given.
"""

from __future__ import annotations

__all__ = ["SEED_MEANS", "SEED_QUOTES"]

#: display -> quantity (identification.csv column) -> the seed's mean over all participants
SEED_MEANS: dict[str, dict[str, float]] = {
    "compensatory": {
        "K_p": 2.96,
        "tau_L_s": 0.20,
        "tau_e_s": 0.24,
        "w_nm_rad_s": 12.37,
        "zeta_nm": 0.36,
        "vaf_pct": 75.85,
        "wc_rad_s": 2.73,
        "phim_deg": 64.19,
    },
    "pursuit": {
        "K_p": 3.31,
        "tau_L_s": 0.15,
        "tau_e_s": 0.23,
        "w_nm_rad_s": 12.24,
        "zeta_nm": 0.28,
        "vaf_pct": 80.93,
        "wc_rad_s": 2.81,
        "phim_deg": 60.61,
    },
}

#: where each number stands in the seed text (000_504e17ffc05ffb49.txt)
SEED_QUOTES: dict[str, str] = {
    "parameters": "Appendix E, line 1604",
    "crossover": "Section IV.A, line 1243 (Fig. 16); Conclusion, line 1332",
    "method": "Appendix E, lines 1597-1602",
}
