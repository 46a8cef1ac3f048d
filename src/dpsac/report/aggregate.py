"""Statistics over tasks with rliable (Agarwal et al., 2021, "Deep RL at the edge of the statistical precipice").

IQM, median, mean and optimality gap with stratified-bootstrap 95% CIs, the probability of improvement of each
label over each other, and performance profiles, on scores normalised per task as
(return - random) / (reference - random). Each run contributes its return at one step per task: the last
evaluation step every seed of every label on that task reached, so that no label is read later than another.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dpsac.config import ConfigError, task_name
from dpsac.report.stats import Group, display, fmt_steps, label_order, window_mask

# D4RL's random-policy and expert returns for these tasks (its REF_MIN_SCORE / REF_MAX_SCORE; Fu et al., 2020),
# measured on the -v2 tasks. For the -v5 tasks they are a common scale, not an exact one (SPEC A6): pass your
# own with --random-score / --reference-score to replace them.
D4RL_RANDOM = {"Ant": -325.6, "HalfCheetah": -280.178953, "Hopper": -20.272305, "Walker2d": 1.629008}
D4RL_EXPERT = {"Ant": 3879.7, "HalfCheetah": 12135.0, "Hopper": 3234.3, "Walker2d": 4592.3}
METRICS = ("IQM", "Median", "Mean", "Optimality gap")


@dataclass(frozen=True)
class Normaliser:
    random: float
    reference: float
    source: str

    def __call__(self, returns: np.ndarray) -> np.ndarray:
        return (returns - self.random) / (self.reference - self.random)


@dataclass(frozen=True)
class Aggregate:
    tasks: tuple[str, ...]
    steps: dict[str, int]  # task -> the step its scores are read at
    labels: tuple[str, ...]
    seeds: dict[str, tuple[int, ...]]  # label -> the seeds in its score matrix
    normalisers: dict[str, Normaliser]
    scores: dict[str, np.ndarray]  # label -> [runs, tasks] normalised scores
    point: dict[str, dict[str, float]]  # label -> metric -> point estimate
    ci: dict[str, dict[str, tuple[float, float]]]  # label -> metric -> (low, high)
    improvement: dict[tuple[str, str], tuple[float, float, float]]  # (x, y) -> P(X > Y), low, high
    taus: np.ndarray  # [thresholds] of the performance profiles
    profiles: dict[str, np.ndarray]  # label -> [thresholds] fraction of runs above each
    profile_cis: dict[str, np.ndarray]  # label -> [2, thresholds]
    reps: int
    window: int = 0  # each score the mean of the run's evaluations in (step - window, step]; 0: the one at step

    def to_dict(self) -> dict[str, Any]:
        return {
            "tasks": list(self.tasks),
            "steps": self.steps,
            "window": self.window,
            "normalisers": {t: vars(n) for t, n in self.normalisers.items()},
            "reps": self.reps,
            "labels": {
                lb: {
                    "seeds": list(self.seeds[lb]),
                    "scores": self.scores[lb].tolist(),
                    **{m: {"point": self.point[lb][m], "ci95": list(self.ci[lb][m])} for m in METRICS},
                }
                for lb in self.labels
            },
            "probability_of_improvement": [
                {"x": x, "y": y, "p": p, "ci95": [lo, hi]} for (x, y), (p, lo, hi) in self.improvement.items()
            ],
            "performance_profiles": {
                "taus": self.taus.tolist(),
                **{
                    lb: {"fraction_above": self.profiles[lb].tolist(), "ci95": self.profile_cis[lb].tolist()}
                    for lb in self.labels
                },
            },
        }


def normalisers(
    envs: Sequence[str], random_scores: Mapping[str, float], reference_scores: Mapping[str, float]
) -> tuple[dict[str, Normaliser], list[str]]:
    """Per task: the user's random and reference returns (by full id or task name), else D4RL's, else none."""
    out: dict[str, Normaliser] = {}
    notes: list[str] = []
    for env in envs:
        name = task_name(env)
        rnd = random_scores.get(env, random_scores.get(name))
        ref = reference_scores.get(env, reference_scores.get(name))
        source = "given"
        if rnd is None and ref is None and name in D4RL_RANDOM:
            rnd, ref, source = D4RL_RANDOM[name], D4RL_EXPERT[name], "D4RL random/expert (-v2 tasks)"
        elif (rnd is None) != (ref is None) and name in D4RL_RANDOM:
            rnd = D4RL_RANDOM[name] if rnd is None else rnd
            ref = D4RL_EXPERT[name] if ref is None else ref
            source = "given, and D4RL for the other"
        if rnd is None or ref is None:
            notes.append(f"{env}: no random and reference returns to normalise by (--random-score/--reference-score)")
            continue
        if ref == rnd:
            raise ConfigError(f"reference score of {env} ({ref}) is invalid: must differ from its random score")
        out[env] = Normaliser(float(rnd), float(ref), source)
    return out, notes


@contextlib.contextmanager
def _seeded_global_numpy(seed: int) -> Iterator[None]:
    """rliable's stratified bootstrap draws from numpy's global generator (it ignores random_state): seed that."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(saved)


def probability_of_improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """P(X > Y) averaged over the tasks, ties counted half: rliable's ``metrics.probability_of_improvement`` to the
    digit (its Mann-Whitney U is this count), without scipy's test for each task of each bootstrap resample, which
    took most of a report's time. ``scores_*``: [runs, tasks]."""
    per_task: list[float] = []
    for x, y in zip(scores_x.T, scores_y.T, strict=True):
        if np.array_equal(x, y):
            per_task.append(0.5)
        elif np.isnan(x).any() or np.isnan(y).any():  # as scipy's test propagates a NaN
            per_task.append(np.nan)
        else:
            greater, ties = (x[:, None] > y[None, :]).sum(), (x[:, None] == y[None, :]).sum()
            per_task.append((greater + 0.5 * ties) / (len(x) * len(y)))
    return float(np.mean(per_task))


def score_distribution(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """The fraction of all runs' scores on all tasks above each tau: rliable's ``library.score_distributions`` to the
    digit (both count, then divide), for every tau at once instead of a Python call each. [taus]."""
    return (np.asarray(scores)[..., None] > np.asarray(taus)).reshape(-1, len(taus)).mean(axis=0)


def aggregate(
    groups: Sequence[Group],
    random_scores: Mapping[str, float],
    reference_scores: Mapping[str, float],
    reps: int,
    seed: int = 0,
    window: int = 0,
) -> tuple[Aggregate | None, list[str]]:
    """The rliable statistics, or None with the reason in the notes when too little is comparable.

    Each run's score on a task is its return at the last step all the task's curves reach; with ``window`` > 0,
    the mean of its evaluations in (step - window, step] (as ``compare``'s window).
    """
    groups = [g for g in groups if g.has_curve]
    labels = sorted({g.label for g in groups}, key=label_order)
    envs = sorted({g.env for g in groups})
    norms, notes = normalisers(envs, random_scores, reference_scores)
    by_key = {(g.env, g.label): g for g in groups}
    tasks: list[str] = []
    steps: dict[str, int] = {}
    for env in norms:
        missing = [display(lb) for lb in labels if (env, lb) not in by_key]
        if missing:
            notes.append(f"{env}: left out of the aggregate, as {', '.join(missing)} have no curve on it")
            continue
        common = by_key[(env, labels[0])].steps
        for lb in labels[1:]:
            common = np.intersect1d(common, by_key[(env, lb)].steps)
        if not len(common):
            notes.append(f"{env}: left out of the aggregate, as its curves share no evaluation step")
            continue
        tasks.append(env)
        steps[env] = int(common[-1])
        if any(by_key[(env, lb)].steps[-1] > steps[env] for lb in labels):
            notes.append(
                f"{env}: scores read at step {steps[env]} ({fmt_steps(steps[env])}), the last one all its curves "
                "reached; some curves go further"
            )
    if not tasks:
        return None, [*notes, "no task has every label's curve and a normalisation: no aggregate statistics"]
    seeds: dict[str, tuple[int, ...]] = {}
    scores: dict[str, np.ndarray] = {}
    for lb in labels:
        common_seeds = set(by_key[(tasks[0], lb)].seeds)
        for env in tasks[1:]:
            common_seeds &= set(by_key[(env, lb)].seeds)
        seeds[lb] = tuple(sorted(common_seeds))
        dropped = sorted({s for env in tasks for s in by_key[(env, lb)].seeds} - common_seeds)
        if dropped:
            notes.append(
                f"{display(lb)}: seed(s) {', '.join(map(str, dropped))} left out of the aggregate, "
                "as they lack some task (stratified bootstrap needs every seed on every task)"
            )
        cols = []
        for env in tasks:
            g = by_key[(env, lb)]
            rows = [g.seeds.index(s) for s in seeds[lb]]
            if window:
                cols.append(norms[env](g.values[rows][:, window_mask(g.steps, steps[env], window)].mean(axis=1)))
            else:
                cols.append(norms[env](g.values[rows, int(np.searchsorted(g.steps, steps[env]))]))
        scores[lb] = np.stack(cols, axis=1)  # [runs, tasks]
    for lb in labels:
        if len(seeds[lb]) == 1:
            notes.append(f"{display(lb)}: one seed per task, so its bootstrap CIs have zero width")
    empty = [lb for lb in labels if scores[lb].shape[0] == 0]
    if empty:
        return None, [*notes, f"{', '.join(map(display, empty))} have no seed on every task: no aggregate statistics"]
    estimate = _estimate(tuple(tasks), steps, tuple(labels), seeds, {t: norms[t] for t in tasks}, scores, reps, seed)
    return dataclasses.replace(estimate, window=window), notes


def _estimate(
    tasks: tuple[str, ...],
    steps: dict[str, int],
    labels: tuple[str, ...],
    seeds: dict[str, tuple[int, ...]],
    norms: dict[str, Normaliser],
    scores: dict[str, np.ndarray],
    reps: int,
    seed: int,
) -> Aggregate:
    from rliable import library, metrics

    def four(x: np.ndarray) -> np.ndarray:
        return np.array(
            [
                metrics.aggregate_iqm(x),
                metrics.aggregate_median(x),
                metrics.aggregate_mean(x),
                metrics.aggregate_optimality_gap(x),
            ]
        )

    with _seeded_global_numpy(seed):
        point_arr, ci_arr = library.get_interval_estimates(scores, four, reps=reps)
        pairs = {f"{x},{y}": (scores[x], scores[y]) for x, y in itertools.permutations(labels, 2)}
        # rliable returns {pair: point} and {pair: [2, 1] interval}; with one label there is no pair to estimate
        poi_point: dict[str, np.ndarray] = {}
        poi_ci: dict[str, np.ndarray] = {}
        if pairs:
            poi_point, poi_ci = library.get_interval_estimates(pairs, probability_of_improvement, reps=reps)
        everything = np.concatenate([s.ravel() for s in scores.values()])
        taus = np.linspace(min(0.0, float(everything.min())), max(1.0, float(everything.max())), 101)
        profiles, profile_cis = library.create_performance_profile(
            scores, taus, custom_profile_func=score_distribution, reps=reps
        )
    improvement: dict[tuple[str, str], tuple[float, float, float]] = {}
    for x, y in itertools.permutations(labels, 2):
        lo, hi = np.ravel(poi_ci[f"{x},{y}"])  # [2, 1]
        improvement[(x, y)] = (float(poi_point[f"{x},{y}"]), float(lo), float(hi))
    return Aggregate(
        tasks=tasks,
        steps=steps,
        labels=labels,
        seeds=seeds,
        normalisers=norms,
        scores=scores,
        point={lb: {m: float(point_arr[lb][i]) for i, m in enumerate(METRICS)} for lb in labels},
        ci={
            lb: {m: (float(ci_arr[lb][0, i]), float(ci_arr[lb][1, i])) for i, m in enumerate(METRICS)} for lb in labels
        },
        improvement=improvement,
        taus=taus,
        profiles={lb: np.asarray(profiles[lb]) for lb in labels},
        profile_cis={lb: np.asarray(profile_cis[lb]) for lb in labels},
        reps=reps,
    )
