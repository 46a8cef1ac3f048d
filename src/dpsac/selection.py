"""DP-SAC's selection rule, defined once: which of the K policies' samples is kept (Algorithm 1, lines 6, 18, 24).

m = argmin_k s log pi_k(a_k|s), with the rule's sign s from ``SIGN`` (SPEC A1); a tie goes to the first
member, as argmin takes the first. ``select`` computes it with either array module: ``losses.select`` runs it
in JAX, ``Policy.normalized`` in numpy, and ``export.py`` writes its ArgMin or ArgMax (``extremum``) into the
ONNX graph, held to ``select`` by tests/test_selection.py. It imports neither JAX nor numpy: a loaded policy
runs without JAX.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any, Literal

from dpsac.config import Select, SelectScope

# The sign of log pi each rule minimises: min-logp the formulas as printed, max-logp the words (least entropy)
SIGN: dict[Select, Literal[1, -1]] = {"min-logp": 1, "max-logp": -1}


def extremum(rule: Select) -> Literal["min", "max"]:
    """The log pi the rule keeps: argmin_k s log pi_k is argmin_k log pi_k for s = 1, argmax for s = -1."""
    return "min" if SIGN[rule] == 1 else "max"


def select(logp: Any, rule: Select, scope: SelectScope, xp: ModuleType) -> Any:
    """The selected member m [B] of each transition, from logp [K, B], computed with ``xp`` (numpy or jax.numpy).

    scope: "sample" chooses per transition; "batch" one member for the minibatch, by mean log pi (SPEC A2).
    """
    score = logp if SIGN[rule] == 1 else -logp  # a negation, not a product by s: the jitted programs stay as they were
    if scope == "batch":
        return xp.broadcast_to(xp.argmin(xp.mean(score, axis=1)), logp.shape[1:])
    return xp.argmin(score, axis=0)
