"""The paper's figures as scenarios: what bare ``accfb-sim`` runs and records.

Figs. 2 and 3 use the paper's formulation (its equations, one window reset at t_max); the fourth
recording is Fig. 3 again with the recommended settings (the integral set, two windows).
"""

from __future__ import annotations

from .scenario import Scenario

FIG3_SNR_DB = 25.0  # the paper's Fig. 3
FIG3_SEED = 1

_PAPER = dict(equations="paper", windows=1)

FIGURES: dict[str, Scenario] = {
    "fig2_noise_free": Scenario(law="exact", **_PAPER),
    "fig2_paper_law": Scenario(law="paper", **_PAPER),
    "fig3_snr25": Scenario(law="exact", noise_snr_db=FIG3_SNR_DB, seed=FIG3_SEED, **_PAPER),
    "fig3_integral_snr25": Scenario(law="exact", noise_snr_db=FIG3_SNR_DB, seed=FIG3_SEED),
}
