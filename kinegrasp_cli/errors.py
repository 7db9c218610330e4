"""One exception hierarchy for everything kinegrasp reports to a user.

Every error a user can cause (a malformed problem file, a URDF that does not parse, a results
file that is not ours) derives from :class:`KinegraspError`; the CLI turns those into exit code 2
and one line per problem, without a traceback.  Anything else is a bug.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable


class KinegraspError(Exception):
    """Base of every error kinegrasp raises on purpose.

    ``problems`` holds one human-readable line per problem, already prefixed with its location
    (``file: key.path: expected X, got Y``).
    """

    def __init__(self, problems: str | Iterable[str]):
        if isinstance(problems, str):
            problems = [problems]
        self.problems: tuple[str, ...] = tuple(problems)
        if not self.problems:
            raise ValueError("an error needs at least one problem line")
        super().__init__("\n".join(self.problems))


class ConfigError(KinegraspError):
    """A problem or sweep file is malformed (collected: one line per problem)."""


class HandModelError(KinegraspError):
    """A URDF or a hand description does not make a usable hand."""


class ShapeError(KinegraspError):
    """An object description does not make a usable surface."""


class StoreError(KinegraspError):
    """A results file cannot be read or written."""


class SolverError(KinegraspError):
    """A solve cannot be set up (never raised for a restart that merely fails: that is a status)."""


class SimulationError(KinegraspError):
    """A physics replay cannot be set up (bad options, or a file without what it needs)."""


# -------------------------------------------------------------------- the messages' wording
def fmt_num(x: float) -> str:
    """A number as a message shows it (``repr``; ``nan``, ``inf`` and ``-inf`` spelled out)."""
    if isinstance(x, float) and math.isnan(x):
        return "nan"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices`` (case-insensitive), or ``""``."""
    choices = list(choices)
    lowered = {c.lower(): c for c in choices}
    match = difflib.get_close_matches(str(word).lower(), list(lowered), n=1, cutoff=0.6)
    return f" (did you mean '{lowered[match[0]]}'?)" if match else ""
