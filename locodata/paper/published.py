"""The paper's published results (GRoQ-LoCO Table 2 and the appendix tables), as data.

Used by evaluation to print our results beside the paper's. Transcribed from
../shared/paper/groq-loco.tex; ``True`` = all 8 stairs climbed.
"""

from __future__ import annotations

STAIR_HEIGHTS = (0.13, 0.17, 0.21, 0.25, 0.29)

#: Table 2: setting -> robot -> (paper mode label, success per stair height).
STAIR_TABLE: dict[str, dict[str, tuple[str, tuple[bool, ...]]]] = {
    "1": {
        "go1": ("ZS", (True, True, False, False, False)),
        "stoch5": ("ZS", (True, True, True, True, True)),
        "b1": ("ZS", (True, True, True, True, True)),
        "b2": ("FO", (True, True, True, True, True)),
        "aliengo": ("SO", (True, True, True, False, False)),
        "stoch3": ("SO", (True, True, True, True, True)),
    },
    "2": {
        "go1": ("FO", (True, True, False, False, False)),
        "stoch5": ("ZS", (True, True, True, False, False)),
        "b1": ("ZS", (True, True, True, True, True)),
        "b2": ("SO", (True, True, True, True, True)),
        "aliengo": ("ZS", (True, True, False, False, False)),
        "stoch3": ("FO", (True, True, True, True, False)),
    },
    "3": {
        "go1": ("FO", (True, True, False, False, False)),
        "stoch5": ("ZS", (True, True, True, True, True)),
        "b1": ("ZS", (True, True, True, True, True)),
        "b2": ("ZS", (True, True, True, True, True)),
        "aliengo": ("SO", (True, True, True, False, False)),
        "stoch3": ("SO", (True, True, True, True, True)),
    },
    "4": {
        "go1": ("SO", (True, True, False, False, False)),
        "stoch5": ("ZS", (True, True, False, False, False)),
        "b1": ("ZS", (True, True, False, False, False)),
        "b2": ("ZS", (True, False, False, False, False)),
        "aliengo": ("ZS", (True, True, False, False, False)),
        "stoch3": ("FO", (True, True, False, False, False)),
    },
    "5": {
        "go1": ("ZS", (True, True, True, False, False)),
        "stoch5": ("ZS", (True, True, True, True, True)),
        "b1": ("ZS", (True, True, True, True, True)),
        "b2": ("SO", (True, True, True, True, True)),
        "aliengo": ("SO", (True, True, True, True, False)),
        "stoch3": ("SO", (True, True, True, True, True)),
    },
}

#: Appendix: Lite3 and X30 zero-shot stairs per setting.
STAIR_TABLE_NEW_ROBOTS: dict[str, dict[str, tuple[str, tuple[bool, ...]]]] = {
    "1": {"lite3": ("ZS", (True, True, False, False, False)),
          "x30": ("ZS", (True, True, True, True, False))},
    "2": {"lite3": ("ZS", (False, False, False, False, False)),
          "x30": ("ZS", (True, True, True, False, False))},
    "3": {"lite3": ("ZS", (True, False, False, False, False)),
          "x30": ("ZS", (True, True, True, False, False))},
    "4": {"lite3": ("ZS", (True, True, True, False, False)),
          "x30": ("ZS", (True, True, False, False, False))},
    "5": {"lite3": ("ZS", (True, True, False, False, False)),
          "x30": ("ZS", (True, True, True, True, False))},
}

#: Appendix slope table for the new robots: robot -> smooth (25, 30, 40), rough (25, 30, 40).
SLOPE_TABLE_NEW_ROBOTS = {
    "lite3": ((True, True, False), (True, True, False)),
    "x30": ((True, True, True), (True, True, True)),
}
#: Main text: Stoch5, Aliengo, B2 and B1 succeed on all smooth and rough slopes up to 40 degrees.
SLOPE_ALL_SUCCESS_ROBOTS = ("stoch5", "aliengo", "b2", "b1")
