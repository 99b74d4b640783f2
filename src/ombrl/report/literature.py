"""The published numbers the report sets beside ours, each typed once: the paper's environment and dataset
levels, its Table 1 (static metrics), its Table 2 (its own MOPO agents), the other methods' rows of its
Table 3 (D4RL Hopper), and the families its findings name. Every family named here is a registered one
(tests/test_structure.py checks).

Table 3 prints the paper's own agents rounded to one decimal (66.9 ± 5.1 for 66.96 ± 5.14); the report
takes them from Table 2 at its precision instead, so that the two never disagree."""

from __future__ import annotations

from ombrl.errors import ConfigError

LEVELS = ("medium-expert", "medium-replay", "medium",
          "random")  # longest first: names are matched by substring
PAPER_ENV = "hopper"
"""The only environment the paper tuned and reported (its Tables 3 and 4)."""


def dataset_level(name: str) -> str:
    """The D4RL level in a dataset's name (hopper-medium-v2.hdf5, hopper-medium-replay-n100000-s0.hdf5,
    ...)."""
    for level in LEVELS:
        if f"-{level}" in name or name.startswith(level):
            return level
    raise ConfigError(f"no paper preset for dataset {name!r}: its name names none of the levels "
                      f"{', '.join(LEVELS)}", "the paper tuned only those four Hopper datasets; pass the "
                      "hyperparameters explicitly instead of --preset paper")


PAPER_STATIC = {
    "random": {"dmdn": (976, 146, 8017, 190), "darmdn": (1141, 134, 5011, 377), "ens": (304, 217, 9442, 190)},
    "medium": {"dmdn": (1322, 117, 9938, 84), "darmdn": (1473, 56, 9586, 112), "ens": (341, 233, 9296, 143)},
    "medium-replay": {"dmdn": (361, 120, 9817, 141), "darmdn": (575, 65, 9580, 141),
                      "ens": (219, 190, 6982, 115)},
    "medium-expert": {"darmdn": (1675, 59, 8814, 160), "ens": (452, 227, 9727, 108)},
}
"""The paper's Table 1 (Hopper-v2 D4RL): LR, KS/1e-3, R2(10)/1e-4, KS(10)/1e-3 per level and family."""

PAPER_DYNAMIC = {"random": {"darmdn": "31.34 ± 0.41", "dmdn": "17.54 ± 7.96", "ens": "31.97 ± 0.21"},
                 "medium": {"darmdn": "66.96 ± 5.14", "dmdn": "33.12 ± 4.84", "ens": "14.12 ± 10.76"},
                 "medium-replay": {"darmdn": "70.57 ± 19.86", "dmdn": "33.16 ± 1.54",
                                   "ens": "28.96 ± 12.89"},
                 "medium-expert": {"darmdn": "64.18 ± 20.39", "ens": "32.10 ± 0.54"}}
"""The paper's Table 2: best-agent score, mean ± 90% Gaussian CI over 3 seeds, per level and family."""

PAPER_ORDER = ("darmdn", "dmdn", "ens")
"""The paper's families in the order its Table 1 finds them on one-step LR and KS, best first."""

PAPER_PIT_PILED = "ens"
"""The family whose PIT the paper's Figure 2 finds piled at 0.5 (it overestimates its error)."""

PAPER_LONG_HORIZON = ("darmdn", "dmdn")
"""(worse, better) at R2(10) and KS(10) in the paper's Table 1."""

PAPER_BEST = "darmdn"
"""The family whose MOPO agents the paper finds best and reports as its own (Table 3's column)."""

PAPER_CORRELATIONS = "medium: LR rho 1.0 (r 0.93), KS(1) rho 1.0 (r 0.83); most datasets alike"
"""How the paper finds LR and KS(1) ranking the models as their agents rank (Spearman rho, Pearson r)."""

PAPER_COLUMN = f"paper ({PAPER_BEST.upper()})"
"""Table 3's column of the paper's own agents (its PAPER_BEST row of Table 2)."""

OTHER_METHODS = {
    "random": {"BC": "1.6", "MOPO": "11.7 ± 0.1", "COMBO": "17.9", "MOReL": "53.6", "SAC": "11.3",
               "BEAR": "9.5", "BRAC-v": "12.0", "CQL": "10.8"},
    "medium": {"BC": "29.0", "MOPO": "28.0 ± 4.0", "COMBO": "94.9", "MOReL": "95.4", "SAC": "0.8",
               "BEAR": "47.6", "BRAC-v": "32.3", "CQL": "86.6"},
    "medium-replay": {"BC": "11.8", "MOPO": "67.5 ± 8.0", "COMBO": "73.1", "MOReL": "93.6", "SAC": "1.9",
                      "BEAR": "10.8", "BRAC-v": "0.9", "CQL": "48.6"},
    "medium-expert": {"BC": "111.9", "MOPO": "23.7 ± 1.95", "COMBO": "111.1", "MOReL": "108.7",
                      "SAC": "1.6", "BEAR": "4.0", "BRAC-v": "0.8", "CQL": "111.0"},
}
"""The other rows of the paper's Table 3, as it prints them (MBRL rows from their papers, the rest from the
D4RL paper)."""


def table3_literature(level: str) -> dict[str, str]:
    """Table 3's literature cells for a D4RL level, in the paper's column order: BC, the paper's own agents
    (PAPER_BEST's, from its Table 2), then the other methods."""
    others = OTHER_METHODS[level]
    return {"BC": others["BC"], PAPER_COLUMN: PAPER_DYNAMIC[level][PAPER_BEST],
            **{k: v for k, v in others.items() if k != "BC"}}
