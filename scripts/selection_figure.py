"""Draw the figure of DP-SAC's selection rule for the documentation: docs/img/selection.svg.

    python scripts/selection_figure.py     (needs matplotlib: pip install -e '.[report]')

One state s, a one-dimensional action. Two squashed-Gaussian policies, a narrow pi_1 and a wide pi_2, each
sample an action a_k = tanh(mean_k + std_k eps_k); the rule compares log pi_k(a_k | s), each sample under its own
policy, and keeps one: ``min-logp`` the less likely sample, ``max-logp`` the more likely one. The densities
include the tanh change of variables, as the agent's log-probabilities do. The numbers are an illustration,
not a trained policy's.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent.parent / "docs" / "img" / "selection.svg"
# (mean, std) before the tanh, and the standard normal noise of each policy's sample
POLICIES = {"1": (0.4, 0.25), "2": (-0.3, 0.7)}
NOISE = {"1": 0.8, "2": -0.9}
COLORS = {"1": "#1f77b4", "2": "#7b3294"}
# where each curve's name and each sample's note go (data coordinates; offsets in points)
NAME_AT = {"1": (0.12, 1.0, "right"), "2": (0.8, 0.45, "left")}
NOTE_OFFSET = {"1": (0, 30), "2": (12, 8)}


def log_prob(a: np.ndarray, mean: float, std: float) -> np.ndarray:
    """log pi(a) of a = tanh(u), u ~ N(mean, std^2): the Gaussian log-density minus log(1 - a^2)."""
    u = np.arctanh(a)
    return -0.5 * ((u - mean) / std) ** 2 - math.log(std) - 0.5 * math.log(2 * math.pi) - np.log1p(-(a**2))


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"svg.hashsalt": "dpsac-selection", "svg.fonttype": "none", "font.size": 10})
    a = np.linspace(-0.995, 0.995, 801)
    samples = {k: math.tanh(m + s * NOISE[k]) for k, (m, s) in POLICIES.items()}
    logps = {k: float(log_prob(np.array(samples[k]), *POLICIES[k])) for k in POLICIES}
    m = min(logps, key=logps.__getitem__)  # min-logp: argmin_k log pi_k(a_k | s)

    fig, ax = plt.subplots(figsize=(7.2, 3.3))
    for k, (mean, std) in POLICIES.items():
        density = np.exp(log_prob(a, mean, std))
        ax.plot(a, density, color=COLORS[k], lw=1.8)
        nx, ny, ha = NAME_AT[k]
        ax.text(nx, ny, f"$\\pi_{k}(\\cdot\\,|\\,s)$", color=COLORS[k], ha=ha, fontsize=12)
        x, y = samples[k], math.exp(logps[k])
        ax.vlines(x, 0, y, color=COLORS[k], lw=1, ls="--")
        ax.plot([x], [y], "o", color=COLORS[k], ms=6)
        ax.annotate(
            f"$a_{k} \\sim \\pi_{k}$\n$\\log \\pi_{k}(a_{k}\\,|\\,s) = {logps[k]:.2f}$",
            (x, y),
            xytext=NOTE_OFFSET[k],
            textcoords="offset points",
            color=COLORS[k],
        )
    ax.plot([samples[m]], [math.exp(logps[m])], "o", ms=15, mfc="none", mec="black", mew=1.4)
    other = next(k for k in POLICIES if k != m)
    ax.text(
        0.02,
        0.97,
        f"min-logp keeps $a_{m}$: $m = \\arg\\min_k \\log \\pi_k(a_k\\,|\\,s) = {m}$ (circled)\n"
        f"max-logp would keep $a_{other}$",
        transform=ax.transAxes,
        va="top",
    )
    ax.set_xlim(-1, 1)
    ax.set_ylim(0, 2.45)
    ax.set_xlabel("action $a$ (the agent's range, [-1, 1])")
    ax.set_ylabel("density at state $s$")
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, format="svg", metadata={"Date": None})
    print(OUT)


if __name__ == "__main__":
    main()
