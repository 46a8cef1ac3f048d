"""The project's earlier findings held against the study, by the rules of the plan's last addendum (docs/study/plan.md).

    python experiments/earlier_findings.py [--study docs/study/summary.json]
        [--at-steps docs/study/at-steps/summary.json] [--out docs/study/earlier.md]

The earlier findings are those of docs/overestimation (seeds 10-14, 5 runs per label, Hopper-v5 and Walker2d-v5).
Each is judged by one figure of the study: a task's verdict from `dpsac study report` (STUDY, its "study"
block), or a bias figure of each seed's value at the step from `dpsac report docs/study/runs --out
docs/study/at-steps --budgets 50000 100000 --compare dpsac:sac` (AT_STEPS). OUT gets the table, and OUT with the
suffix .json the same judgements for a program.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dpsac.config import ConfigError
from dpsac.report.compare import leader, signed_interval
from dpsac.runs import atomic_write_bytes

STUDY = Path("docs/study/summary.json")
AT_STEPS = Path("docs/study/at-steps/summary.json")
OUT = Path("docs/study/earlier.md")
HOLDS = "holds"
Judged = tuple[str, str]  # (the study's figure, what it says of the finding)


class Figures:
    """The study's figures that the addendum names, read from the two summaries."""

    def __init__(self, study: dict[str, Any], at_steps: dict[str, Any]) -> None:
        if "study" not in study:
            raise ConfigError(
                'study summary is invalid: it has no "study" block (make it with dpsac study report --out docs/study)'
            )
        missing = [k for k in ("groups", "bias_comparisons") if k not in at_steps]
        if missing:
            raise ConfigError(f"at_steps summary is invalid: it has no {missing} (make it with dpsac report)")
        self.tasks: dict[str, Any] = study["study"]["tasks"]
        self.at_steps = at_steps

    def verdicts(self, env: str) -> list[tuple[str, dict[str, Any]]]:
        """The task's verdict and comparison, and the second where a diverged run reached no score."""
        task = self.tasks.get(env)
        if task is None:
            return []
        out = [("", task["comparison"])]
        if "lowest" in task:
            out.append(("with its diverged run scored as the task's lowest: ", task["lowest"]))
        return out

    def sac_bias(self, env: str, step: int) -> dict[str, Any] | None:
        for g in self.at_steps["groups"]:
            if (g["env"], g["label"]) == (env, "sac") and g.get("bias"):
                reading = g["bias"]["budgets"].get(str(step))
                if reading is not None and reading["bias"]["ci95"] is not None:
                    return dict(reading["bias"])
        return None

    def difference(self, env: str, step: int, field: str) -> dict[str, float] | None:
        for c in self.at_steps["bias_comparisons"]:
            if (c["env"], c["a"], c["b"], c["budget"]) == (env, "dpsac", "sac", step):
                d = c["mean_difference"].get(field)
                return None if d is None else dict(d)
        return None


def by_verdict(env: str, rule: Callable[[str], str]) -> Callable[[Figures], Judged]:
    def judge(f: Figures) -> Judged:
        readings = f.verdicts(env)
        if not readings:
            return "not run", "not judged: the study has no comparison on this task"
        figure = "; ".join(f"{why}{leader(c)}, {signed_interval(c['mean_difference'])}" for why, c in readings)
        said = [rule(leader(c)) for _, c in readings]
        return figure, said[0] if len(set(said)) == 1 else f"{said[0]}; {readings[1][0]}{said[1]}"

    return judge


def gain(verdict: str) -> str:
    return {"DP-SAC ahead": HOLDS, "SAC ahead": "contradicted"}.get(verdict, "not confirmed")


def level(verdict: str) -> str:
    return HOLDS if verdict == "no difference shown" else f"does not hold: {verdict}"


def sac_sign(env: str, step: int, above: bool) -> Callable[[Figures], Judged]:
    def judge(f: Figures) -> Judged:
        s = f.sac_bias(env, step)
        if s is None:
            return "-", "not judged: no bias diagnostic at this step"
        (low, high), n = s["ci95"], s["n"]
        ok = low > 0 if above else high < 0
        return f"{s['mean']:+.1f} [{low:+.1f}, {high:+.1f}] ({n} seeds)", HOLDS if ok else "does not hold"

    return judge


def lower_bias(env: str, step: int) -> Callable[[Figures], Judged]:
    def judge(f: Figures) -> Judged:
        d = f.difference(env, step, "bias")
        if d is None:
            return "-", "not judged: too few seeds with the diagnostic"
        return signed_interval(d, 1), HOLDS if d["high"] < 0 else "does not hold"

    return judge


def same_entropy(cells: tuple[tuple[str, int], ...]) -> Callable[[Figures], Judged]:
    def judge(f: Figures) -> Judged:
        found = [(env, step, f.difference(env, step, "bias_entropy")) for env, step in cells]
        if any(d is None for _, _, d in found):
            return "-", "not judged: too few seeds with the diagnostic"
        figure = "; ".join(f"{env} {step // 1000}k {signed_interval(d, 1)}" for env, step, d in found if d)
        apart = [f"{env} at {step // 1000}k" for env, step, d in found if d and not d["low"] <= 0 <= d["high"]]
        return figure, HOLDS if not apart else "does not hold: a difference is shown on " + ", ".join(apart)

    return judge


# the addendum's table: the finding, its earlier figure, and how the study judges it
FINDINGS: tuple[tuple[str, str, Callable[[Figures], Judged]], ...] = (
    (
        "DP-SAC returns more than SAC on Walker2d-v5 at 100k",
        "+620 [99, 1220]; over the last five evaluations +408 [65, 862]",
        by_verdict("Walker2d-v5", gain),
    ),
    ("no return difference on Hopper-v5 at 100k", "-63 [-1103, 712]", by_verdict("Hopper-v5", level)),
    (
        "SAC's critics overestimate at 50k on Walker2d-v5",
        "bias +15.3 [+9.7, +19.1]",
        sac_sign("Walker2d-v5", 50_000, above=True),
    ),
    (
        "SAC's critics underestimate at 100k on Hopper-v5",
        "bias -19.5 [-36.7, -2.2]",
        sac_sign("Hopper-v5", 100_000, above=False),
    ),
    (
        "SAC's critics underestimate at 100k on Walker2d-v5",
        "bias -10.8 [-17.8, -2.1]",
        sac_sign("Walker2d-v5", 100_000, above=False),
    ),
    ("DP-SAC's bias is lower than SAC's at 50k on Hopper-v5", "-27.0 [-49.8, -0.2]", lower_bias("Hopper-v5", 50_000)),
    (
        "DP-SAC does not change the entropy part (Hopper-v5 and Walker2d-v5, 50k and 100k)",
        "every interval holds 0",
        same_entropy(tuple((env, step) for env in ("Hopper-v5", "Walker2d-v5") for step in (50_000, 100_000))),
    ),
)


def judge_all(study: dict[str, Any], at_steps: dict[str, Any]) -> list[dict[str, str]]:
    figures = Figures(study, at_steps)
    out = []
    for finding, earlier, rule in FINDINGS:
        figure, said = rule(figures)
        out.append({"finding": finding, "earlier": earlier, "study": figure, "judged": said})
    return out


def markdown(judged: list[dict[str, str]]) -> str:
    held = [j["finding"] for j in judged if j["judged"] == HOLDS]
    lines = [
        "# The earlier findings, held against the study",
        "",
        f"{len(held)} of the {len(judged)} earlier findings hold in the study"
        + (": " + "; ".join(held) + "." if held else "."),
        "",
        "The earlier findings are [the overestimation study](../overestimation/README.md)'s (seeds 10-14, 5 runs "
        "per label); the study's figures are its seeds 0-9, judged by the rules that "
        "[its plan](plan.md) fixed before its results were read. The verdicts are the study's (each seed's mean "
        "over (75k, 100k]); the bias figures are each seed's value at the step, as the earlier ones were, from "
        "[at-steps/bias.md](at-steps/bias.md), which holds Ant-v5 and HalfCheetah-v5 too. The rows hold ten "
        "intervals at 95%, so one of them may fall on the wrong side of its line by chance alone.",
        "",
        "| earlier finding | earlier (5 and 5 seeds) | the study | it |",
        "|---|---|---|---|",
        *(f"| {j['finding']} | {j['earlier']} | {j['study']} | {j['judged']} |" for j in judged),
        "",
        "Again from the records: `dpsac report docs/study/runs --out docs/study/at-steps --budgets 50000 100000 "
        "--compare dpsac:sac`, then `python experiments/earlier_findings.py`.",
        "",
    ]
    return "\n".join(lines)


def read(path: Path, what: str) -> dict[str, Any]:
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{what}={str(path)!r} is invalid: {e}") from None
    return data


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", type=Path, default=STUDY, help=f"dpsac study report's summary ({STUDY})")
    p.add_argument("--at-steps", type=Path, default=AT_STEPS, help=f"the report at 50k and 100k ({AT_STEPS})")
    p.add_argument("--out", type=Path, default=OUT, help=f"the page (default: {OUT})")
    ns = p.parse_args()
    try:
        judged = judge_all(read(ns.study, "study"), read(ns.at_steps, "at_steps"))
    except ConfigError as e:
        raise SystemExit(f"earlier_findings: {e}") from None
    atomic_write_bytes(ns.out, markdown(judged).encode())
    atomic_write_bytes(ns.out.with_suffix(".json"), (json.dumps(judged, indent=2) + "\n").encode())
    print(f"earlier_findings: {ns.out}")


if __name__ == "__main__":
    main()
