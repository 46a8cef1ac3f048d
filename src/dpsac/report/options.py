"""What a report computes beyond its defaults: the options of ``dpsac report``, checked before anything is read."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from dpsac.config import ConfigError

DEFAULT_BUDGETS = (100_000, 300_000, 1_000_000)


@dataclass(frozen=True)
class ReportOptions:
    """What ``make_report`` computes beyond its defaults; each field is an option of ``dpsac report``.

    Attributes:
        bootstrap_band: shade the 95% bootstrap CI of each curve's mean too, beside the min-max band
            (``--bootstrap-band``).
        reps: bootstrap resamples, for the curves' bands, for rliable's intervals and for ``compare``.
        budgets: the steps at which the tables read each label's return (``--budgets``), where reached.
        random_scores: per task (by id or name), the return of a random policy, for the normalised
            aggregate scores (``--random-score``); by default D4RL's for Ant, HalfCheetah, Hopper, Walker2d.
        reference_scores: per task, the return that scores 1 (``--reference-score``); by default D4RL's
            expert returns.
        seed: the seed of every bootstrap, so that a report is reproducible.
        compare: (A, B) label pairs to compare on each task at each budget, into ``compare.md``
            (``--compare A:B``).
        compare_window: where > 0, each seed's score in ``compare.md`` is the mean of its evaluations in
            (budget - compare_window, budget] instead of the one at the budget (``--compare-window``).
        figures: draw curves, aggregate and bias as PNG and PDF; False writes the tables and summary.json
            alone, with every number the same (``--no-figures``).
    """

    bootstrap_band: bool = False  # shade the 95% bootstrap CI of each curve's mean too
    reps: int = 2000  # bootstrap resamples, for the curves' bands and for rliable
    budgets: tuple[int, ...] = DEFAULT_BUDGETS
    random_scores: Mapping[str, float] = field(default_factory=dict)  # by task id or name
    reference_scores: Mapping[str, float] = field(default_factory=dict)
    seed: int = 0  # of the bootstraps, so that a report is reproducible
    compare: tuple[tuple[str, str], ...] = ()  # (A, B) label pairs for compare.md
    compare_window: int = 0  # steps: compare.md's scores averaged over the evaluations in (budget - window, budget]
    figures: bool = True  # the PNG and PDF figures; the numbers are the same without them

    def to_dict(self) -> dict[str, Any]:
        """What summary.json records of the options (the scores given are in its aggregate's normalisers)."""
        return {
            "bootstrap_band": self.bootstrap_band,
            "reps": self.reps,
            "budgets": list(self.budgets),
            "seed": self.seed,
            "compare": [list(p) for p in self.compare],
            "compare_window": self.compare_window,
            "figures": self.figures,
        }

    def validate(self) -> None:
        if not isinstance(self.reps, int) or self.reps < 1:
            raise ConfigError(f"bootstrap_reps={self.reps!r} is invalid: must be a positive integer")
        if not isinstance(self.compare_window, int) or self.compare_window < 0:
            raise ConfigError(
                f"compare_window={self.compare_window!r} is invalid: must be 0 (off) or a positive number of steps"
            )
        for b in self.budgets:
            if not isinstance(b, int) or b <= 0:
                raise ConfigError(f"budget={b!r} is invalid: must be a positive number of steps")
        for name, table in (("random", self.random_scores), ("reference", self.reference_scores)):
            for env, v in table.items():
                if not math.isfinite(v):
                    raise ConfigError(f"{name} score {env}={v!r} is invalid: must be a finite number")


def parse_scores(kind: str, items: Sequence[str]) -> dict[str, float]:
    """``ENV=RETURN`` items (``--random-score Hopper-v5=-20``) as a mapping; ConfigError for a bad one."""
    out: dict[str, float] = {}
    for item in items:
        env, sep, text = item.rpartition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not env or not math.isfinite(value):
            raise ConfigError(f"{kind} score {item!r} is invalid: must be ENV=RETURN, e.g. Hopper-v5=3234.3")
        out[env] = value
    return out
