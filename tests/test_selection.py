"""DP-SAC's selection rule, defined once in selection.py, and every form of it held to that one definition exactly:
JAX (losses.select), numpy (Policy.normalized) and the ONNX graph's ArgMin/ArgMax with its description, for
every rule, both scopes where they apply, K = 2 and 3 members, on random log-probabilities with ties."""

from __future__ import annotations

import itertools
from typing import Any, get_args

import jax
import jax.numpy as jnp
import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx.utils import Extractor

from dpsac import losses, selection
from dpsac.config import Select, SelectScope
from dpsac.export import describe, onnx_model
from dpsac.policy import Policy

RULES: tuple[Select, ...] = get_args(Select)
SCOPES: tuple[SelectScope, ...] = get_args(SelectScope)
KS = (2, 3)
B, A, D = 512, 3, 5  # transitions, action and observation dims


def by_hand(logp: np.ndarray, rule: Select, scope: SelectScope) -> np.ndarray:
    """SPEC A1/A2 read literally, one transition at a time: the first k whose log pi (or mean log pi) is the least
    (min-logp) or the greatest (max-logp)."""
    best = min if rule == "min-logp" else max
    if scope == "batch":
        means = np.mean(logp, axis=1).tolist()
        return np.full(logp.shape[1], means.index(best(means)))
    return np.array([col.index(best(col)) for col in logp.T.tolist()])


def tied_logp(k: int, seed: int) -> np.ndarray:
    """Random log pi [k, B] where a third of the transitions have the rule's best value twice (the winner's copied
    onto another member, for either rule), 16 have all members equal and 8 a 0.0 against a -0.0."""
    rng = np.random.default_rng(seed)
    logp = rng.normal(0.0, 3.0, (k, B)).astype(np.float32)
    for cols, pick in ((np.arange(16, 176), np.argmin), (np.arange(176, 336), np.argmax)):
        winner = pick(logp[:, cols], axis=0)
        other = (winner + rng.integers(1, k, cols.size)) % k  # any member but the winner, below or above it
        logp[other, cols] = logp[winner, cols]
    logp[:, :16] = logp[0, :16]
    logp[:, 336:344] = 0.0
    logp[rng.integers(0, k, 8), np.arange(336, 344)] = -0.0
    return logp


def batch_logps(k: int) -> list[np.ndarray]:
    """Minibatches for the batch scope: one plain, and ones whose best mean is shared by two members."""
    rng = np.random.default_rng(k)
    plain = rng.normal(0.0, 3.0, (k, B)).astype(np.float32)
    tied = [np.stack([plain[0]] * k)]  # every member's the same minibatch
    if k == 3:
        for shift in (10.0, -10.0):  # members 1 and 2 equal and best, for min-logp then for max-logp
            tied.append(np.stack([plain[1] + np.float32(shift), plain[1], plain[1]]))
    return [plain, *tied]


def last_of_ties(logp: np.ndarray, rule: Select) -> np.ndarray:
    """The rule with the other tie break (the last k): it must differ somewhere, or the ties went untested."""
    score = logp if rule == "min-logp" else -logp
    return score.shape[0] - 1 - np.argmin(score[::-1], axis=0)


def test_each_rule_minimises_one_sign_of_log_pi() -> None:
    assert selection.SIGN == {"min-logp": 1, "max-logp": -1} and set(selection.SIGN) == set(RULES)
    assert [selection.extremum(r) for r in RULES] == ["min", "max"]
    logp = np.array([[1.0, 0.0, 2.0], [1.0, 3.0, 0.0]], np.float32)  # means 1 and 4/3; the first transition tied
    np.testing.assert_array_equal(selection.select(logp, "min-logp", "sample", np), [0, 0, 1])
    np.testing.assert_array_equal(selection.select(logp, "max-logp", "sample", np), [0, 1, 0])
    np.testing.assert_array_equal(selection.select(logp, "min-logp", "batch", np), [0, 0, 0])
    np.testing.assert_array_equal(selection.select(logp, "max-logp", "batch", np), [1, 1, 1])
    level = np.array([[1.0, 2.0], [2.0, 1.0]], np.float32)  # equal means: the first member, either rule
    for rule in RULES:
        np.testing.assert_array_equal(selection.select(level, rule, "batch", np), [0, 0])


@pytest.mark.parametrize("k", KS)
@pytest.mark.parametrize("scope", SCOPES)
@pytest.mark.parametrize("rule", RULES)
def test_jax_and_numpy_compute_the_one_rule(rule: Select, scope: SelectScope, k: int) -> None:
    """losses.select, jitted as the agents run it, and the definition in numpy: the same members and actions."""
    jitted = jax.jit(losses.select, static_argnums=(1, 2))
    cases = [tied_logp(k, seed) for seed in range(3)] if scope == "sample" else batch_logps(k)
    rng = np.random.default_rng(0)
    for logp in cases:
        m = selection.select(logp, rule, scope, np)
        np.testing.assert_array_equal(m, by_hand(logp, rule, scope))
        np.testing.assert_array_equal(np.asarray(jitted(jnp.asarray(logp), rule, scope)), m)
        np.testing.assert_array_equal(np.asarray(losses.select(jnp.asarray(logp), rule, scope)), m)
        a_k = rng.uniform(-1.0, 1.0, (k, B, A)).astype(np.float32)
        np.testing.assert_array_equal(np.asarray(losses.gather(jnp.asarray(a_k), jnp.asarray(m))), a_k[m, np.arange(B)])
    if scope == "sample":
        assert (last_of_ties(cases[0], rule) != selection.select(cases[0], rule, scope, np)).any()
    else:  # the tied minibatches choose the first of the tied members
        chosen = [int(selection.select(c, rule, scope, np)[0]) for c in cases[1:]]
        assert chosen == {"min-logp": [0, 1, 0], "max-logp": [0, 0, 1]}[rule][: len(chosen)]


def random_policy(k: int, rule: Select, act_dim: int = A, swapped: bool = False) -> Policy:
    """A squashed-Gaussian policy of k members with random weights, built by hand. swapped: member 2 is member 1
    with its action dimensions in reverse order, so that both have the same log pi at every state (act_dim 2: the
    sum of two terms is the same either way round) and different actions."""
    rng = np.random.default_rng(k)
    sizes = [D, 16, 16, 2 * act_dim]
    layers = [
        (rng.normal(0.0, 0.7, (k, i, o)).astype(np.float32), rng.normal(0.0, 0.3, (k, o)).astype(np.float32))
        for i, o in itertools.pairwise(sizes)
    ]
    if swapped:
        for i, (w, b) in enumerate(layers):
            last = i == len(layers) - 1
            cols = [*range(act_dim - 1, -1, -1), *range(2 * act_dim - 1, act_dim - 1, -1)] if last else slice(None)
            w[1], b[1] = w[0][:, cols], b[0][cols]
    meta: dict[str, Any] = {
        **{"algo": "dpsac", "env": "Hopper-v5", "kind": "squashed_gaussian", "obs_dim": D, "act_dim": act_dim},
        **{"act_low": [-1.0] * act_dim, "act_high": [1.0] * act_dim, "n_members": k, "hidden": [16, 16]},
        **{"activation": "relu", "log_std_bounds": [-20.0, 2.0], "select": rule, "eval_policy": "select", "step": 1},
    }
    return Policy(layers=layers, meta=meta)


@pytest.mark.parametrize("k", KS)
@pytest.mark.parametrize("rule", RULES)
def test_the_onnx_graph_computes_the_one_rule(rule: Select, k: int) -> None:
    """The exported graph's own selection nodes, cut out of it (logp, a_k -> a, member), on the tied inputs."""
    policy = random_policy(k, rule)
    model = onnx.shape_inference.infer_shapes(onnx_model(policy))
    (argm,) = [n for n in model.graph.node if n.op_type in ("ArgMin", "ArgMax")]
    assert argm.op_type == "Arg" + selection.extremum(rule).capitalize()
    assert all(a.name != "select_last_index" or a.i == 0 for a in argm.attribute)  # ties to the first
    cut = Extractor(model).extract_model(["logp", "a_k"], ["a", "member"])
    session = ort.InferenceSession(cut.SerializeToString(), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(k)
    for seed in range(3):
        logp = tied_logp(k, seed)
        a_k = rng.uniform(-1.0, 1.0, (k, B, A)).astype(np.float32)
        a, member = session.run(["a", "member"], {"logp": logp, "a_k": a_k})
        m = selection.select(logp, rule, "sample", np)
        np.testing.assert_array_equal(member, m)
        np.testing.assert_array_equal(a, a_k[m, np.arange(B)])
    assert f"arg{selection.extremum(rule)}_k log pi_k(a_k|s) (a tie to the lowest k)" in describe(policy)["forward"]


@pytest.mark.parametrize("k", KS)
@pytest.mark.parametrize("rule", RULES)
def test_a_policy_and_its_onnx_export_keep_the_rules_member(rule: Select, k: int) -> None:
    """Whole policies whose members 1 and 2 tie at every state: numpy and ONNX choose by the definition."""
    policy = random_policy(k, rule, act_dim=2, swapped=True)
    obs = np.random.default_rng(0).normal(0.0, 4.0, (B, D)).astype(np.float32)
    a_k, logp = policy._mean_actions(obs)
    assert (logp[0] == logp[1]).all() and (a_k[0] != a_k[1]).any()
    m = selection.select(logp, rule, "sample", np)
    np.testing.assert_array_equal(policy.normalized(obs), a_k[m, np.arange(B)])
    model = onnx_model(policy)
    model.graph.output.extend(onnx.ValueInfoProto(name=name) for name in ("logp", "a_k", "a"))
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    out = dict(zip([o.name for o in session.get_outputs()], session.run(None, {"obs": obs}), strict=True))
    assert (out["logp"][0] == out["logp"][1]).all()  # the tie holds in the graph's arithmetic too
    np.testing.assert_array_equal(out["member"], selection.select(out["logp"], rule, "sample", np))
    np.testing.assert_array_equal(out["member"], m)
    np.testing.assert_array_equal(out["a"], out["a_k"][m, np.arange(B)])
    np.testing.assert_allclose(out["a"], policy.normalized(obs), atol=1e-5)  # tanh and matmul: not bit for bit
    assert set(m.tolist()) == ({0} if k == 2 else {0, 2})  # member 2 ties member 1 and never wins
