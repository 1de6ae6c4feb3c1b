"""Pilot identification from run records (seed Appendix E, Fig. 16).

Non-parametric describing functions at the forcing frequencies (`fourier`), the time-domain
output-error fit of Eq. 3 (`fit`), one record (`record`), many records in parallel (`batch`),
summaries beside the seed's means (`summary`, `seed`) and figures (`plots`). Never imports
pygame or can.
"""
