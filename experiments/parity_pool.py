"""The parity comparison over the seeds of several reports pooled: each seed's return at the reports' last budget.

    python experiments/parity_pool.py docs/parity/summary.json docs/parity/hopper-sac-seeds-5-8/summary.json

Each summary.json (written by ``dpsac report``) holds, in its ``aggregate`` section, every seed's normalised score
on every task at the step the aggregate reads (the last budget all curves reach); undoing the normalisation
(score x (reference - random) + random, with the normalisers in the same file) gives back the seed's mean
evaluation return there. The seeds of a label on a task are pooled over the files (a seed may appear in one file
only: runs of the same seed are not two samples), and each dpsac label is compared with its SB3 one by the
report's own statistics (``dpsac.report.compare.compare_values``: the difference of the means with its bootstrap
interval, the IQMs, their ratio with its interval and the permutation p-value); ``--compare A:B ...`` compares
other pairs of labels (for example a variant against both: ``--compare sac-tanh-eps:sb3-sac sac-tanh-eps:sac``).
This is how seeds whose run directories are gone (only their report is left) join later ones;
``--value TASK:LABEL:SEED=RETURN`` adds a seed whose return is on a page only (for example
``--value Hopper-v5:sac-tanh-eps:0=390``). ``--step N`` reads each seed's evaluation at step N from the reports'
per-seed curves (``groups``) instead of the aggregate's last budget: an earlier budget, such as 50k, pools too.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from dpsac.report.compare import compare_values, ratio


def section(summary: Path, key: str) -> Any:
    """One top-level section of a report's summary.json (None where it has none), or a one-line exit."""
    try:
        return json.loads(summary.read_text()).get(key)
    except (OSError, ValueError, AttributeError) as e:
        raise SystemExit(f"parity_pool: {summary} cannot be read as a report's summary.json ({e})") from None


def seed_values(summary: Path) -> tuple[int, dict[tuple[str, str], dict[int, float]]]:
    """(the step read, {(task, label): {seed: mean evaluation return}}) from one summary.json's aggregate."""
    agg = section(summary, "aggregate") or {}
    if not agg.get("labels"):
        raise SystemExit(f"parity_pool: {summary} has no aggregate section (made by dpsac report)")
    steps = set(agg["steps"].values())
    if len(steps) != 1:
        raise SystemExit(f"parity_pool: {summary} reads its tasks at different steps ({sorted(steps)})")
    out: dict[tuple[str, str], dict[int, float]] = {}
    for label, entry in agg["labels"].items():
        scores = np.asarray(entry["scores"], dtype=np.float64)  # [seeds, tasks]
        for j, task in enumerate(agg["tasks"]):
            norm = agg["normalisers"][task]
            returns = norm["random"] + scores[:, j] * (norm["reference"] - norm["random"])
            out[(task, label)] = dict(zip((int(s) for s in entry["seeds"]), returns.tolist(), strict=True))
    return steps.pop(), out


def curve_values(summary: Path, step: int) -> dict[tuple[str, str], dict[int, float]]:
    """{(task, label): {seed: mean evaluation return at ``step``}} from one summary.json's per-seed curves."""
    out: dict[tuple[str, str], dict[int, float]] = {}
    for g in section(summary, "groups") or []:
        curve = g.get("curve") or {}
        steps = curve.get("steps") or []
        if "per_seed" not in curve:
            raise SystemExit(f"parity_pool: {summary}: {g['env']} / {g['label']} has no per-seed curve")
        if step not in steps:
            have = f"{steps[0]}-{steps[-1]}" if steps else "none"
            raise SystemExit(f"parity_pool: {summary}: {g['env']} / {g['label']} has no evaluation at --step {step} "
                             f"(its curve's steps: {have})")  # fmt: skip
        i = steps.index(step)
        out[(g["env"], g["label"])] = {int(s): float(v[i]) for s, v in curve["per_seed"].items()}
    if not out:
        raise SystemExit(f"parity_pool: {summary} has no per-seed curves (made by dpsac report)")
    return out


def span(seeds: dict[int, float]) -> str:
    """0-4 for a run of seeds, 0, 2, 5 otherwise."""
    ordered = sorted(seeds)
    if ordered == list(range(ordered[0], ordered[-1] + 1)):
        return f"{ordered[0]}-{ordered[-1]}"
    return ", ".join(map(str, ordered))


def pairs(wanted: list[str] | None, labels: set[str]) -> list[tuple[str, str]]:
    """The (A, B) label pairs to compare: ``wanted`` ("A:B"), or each label L against sb3-L where both exist."""
    if wanted is None:
        return sorted((label, f"sb3-{label}") for label in labels if f"sb3-{label}" in labels)
    out = []
    for pair in wanted:
        a, sep, b = pair.partition(":")
        missing = [x for x in (a, b) if x not in labels]
        if not sep or not a or not b or missing:
            raise SystemExit(f"parity_pool: --compare {pair!r} needs A:B of the labels found ({sorted(labels)})")
        out.append((a, b))
    return out


def parse_value(item: str) -> tuple[tuple[str, str], int, float]:
    """``TASK:LABEL:SEED=RETURN`` -> ((task, label), seed, return)."""
    key, sep, ret = item.partition("=")
    parts = key.split(":")
    try:
        if not sep or len(parts) != 3 or not parts[0] or not parts[1]:
            raise ValueError
        return (parts[0], parts[1]), int(parts[2]), float(ret)
    except ValueError:
        raise SystemExit(f"parity_pool: --value {item!r} is invalid: give TASK:LABEL:SEED=RETURN") from None


def add_seeds(pooled: dict[tuple[str, str], dict[int, float]], key: tuple[str, str], by_seed: dict[int, float]) -> None:
    """Pools ``by_seed`` into ``pooled[key]``, refusing a seed given twice (runs of one seed are not two samples)."""
    twice = set(by_seed) & set(pooled.get(key, {}))
    if twice:
        raise SystemExit(f"parity_pool: {key[0]} / {key[1]} seeds {sorted(twice)} are given twice")
    pooled.setdefault(key, {}).update(by_seed)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("summaries", type=Path, nargs="+", help="summary.json files of dpsac report")
    p.add_argument("--compare", nargs="+", metavar="A:B", help="label pairs (default: each L against sb3-L)")
    p.add_argument(
        "--value", action="append", default=[], metavar="TASK:LABEL:SEED=RETURN", help="a seed's return, by hand"
    )
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples (the report's default)")
    p.add_argument("--step", type=int, help="read each seed at this step of its curve (default: the last budget)")
    ns = p.parse_args()
    pooled: dict[tuple[str, str], dict[int, float]] = {}
    steps = set()
    for path in ns.summaries:
        step, values = seed_values(path) if ns.step is None else (ns.step, curve_values(path, ns.step))
        steps.add(step)
        for key, by_seed in values.items():
            add_seeds(pooled, key, by_seed)
    for item in ns.value:
        key, seed, ret = parse_value(item)
        add_seeds(pooled, key, {seed: ret})
    if len(steps) != 1:
        raise SystemExit(f"parity_pool: the files read different steps ({sorted(steps)})")
    step = steps.pop()
    compared = pairs(ns.compare, {label for _, label in pooled})
    print(
        "| task | step | A - B | seeds | A mean ± S.D. | B mean ± S.D. | A IQM [95% CI] | B IQM [95% CI] "
        "| A - B [95% CI] | IQM ratio [95% CI] | perm. p |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for a, b in compared:
        for task in sorted({t for t, _ in pooled}):
            ours, theirs = pooled.get((task, a)), pooled.get((task, b))
            if ours is None or theirs is None:
                continue
            xa = np.array([ours[s] for s in sorted(ours)])
            xb = np.array([theirs[s] for s in sorted(theirs)])
            # dpsac report's draws at its default --seed 0 (each comparison its own generators): a row's interval
            # does not depend on which other pairs are asked for, or in what order
            c = compare_values(task, a, b, step, (step, xa), (step, xb), ns.reps, 0)
            seeds = span(ours) if sorted(ours) == sorted(theirs) else f"{span(ours)} v {span(theirs)}"
            print(
                f"| {task} | {step // 1000}k | {a} - {b} | {seeds} ({len(xa)} v {len(xb)}) "
                f"| {c.a_stat.mean:.0f} ± {c.a_stat.sd:.0f} | {c.b_stat.mean:.0f} ± {c.b_stat.sd:.0f} "
                f"| {c.a_iqm[0]:.0f} [{c.a_iqm[1]:.0f}, {c.a_iqm[2]:.0f}] "
                f"| {c.b_iqm[0]:.0f} [{c.b_iqm[1]:.0f}, {c.b_iqm[2]:.0f}] "
                f"| {c.diff[0]:+.0f} [{c.diff[1]:+.0f}, {c.diff[2]:+.0f}] | {ratio(c)} | {c.iqm_p:.2f} |"
            )


if __name__ == "__main__":
    main()
