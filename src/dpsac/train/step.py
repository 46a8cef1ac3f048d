"""The jitted calls of one environment step, built once from an agent: the update with the next action, the
scan over several updates, the map over a population's seeds, and the minibatch gathered where the buffers are."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from dpsac.config import Config
from dpsac.runs.window import Window, add_to_window

if TYPE_CHECKING:
    from dpsac.agents import Agent

Update = Callable[[Any, dict[str, Any], Window], tuple[Any, Window]]


def update_into_window(agent: Agent) -> Update:
    """One update whose metrics are added to the logging window: (state, batch, window) -> (state, window)."""

    def update(state: Any, batch: dict[str, Any], window: Window) -> tuple[Any, Window]:
        state, metrics = agent.update(state, batch)
        return state, add_to_window(window, metrics, agent.sparse_metrics)

    return update


def scan_updates(update: Update) -> Update:
    """``update`` over U minibatches stacked on a leading axis, as one ``lax.scan``: the same as U calls."""
    import jax

    def many(state: Any, batches: dict[str, Any], window: Window) -> tuple[Any, Window]:
        def body(carry: tuple[Any, Window], batch: dict[str, Any]) -> tuple[tuple[Any, Window], None]:
            state, window = carry
            return update(state, batch, window), None

        (state, window), _ = jax.lax.scan(body, (state, window), batches)
        return state, window

    return many


def over_lanes(f: Callable[..., Any], n: int) -> Callable[..., Any]:
    """``f`` mapped over the leading (seed) axis of every argument and result.

    One seed calls ``f`` itself on the squeezed arrays (a vmap over one lane is slower on CPU, and the squeeze
    is free inside the jit).
    """
    import jax

    if n > 1:
        return jax.vmap(f)

    def one(*args: Any) -> Any:
        return jax.tree.map(lambda x: x[None], f(*jax.tree.map(lambda x: x[0], args)))

    return one


class Step:
    """The compiled calls the loop makes for ``lanes`` seeds, each over all of them at once."""

    def __init__(self, agent: Agent, cfg: Config, lanes: int, gather: Callable[[Any], dict[str, Any]]) -> None:
        """``gather``: the minibatches of what the population's buffers drew (``Buffers.gather``)."""
        import jax

        def explore(policy: Any, obs: Any, key: Any) -> tuple[Any, Any]:
            key, sub = jax.random.split(key)
            return agent.explore(policy, obs[None], sub)[0], key

        update = update_into_window(agent)
        update = update if cfg.updates_per_step == 1 else scan_updates(update)  # U updates: one call, not U

        def update_and_act(state: Any, batch: Any, window: Window, obs: Any, key: Any) -> tuple[Any, Any, Any, Any]:
            # the update, then the next action from the updated policy (Algorithm 1's order): one call a step
            state, window = update(state, batch, window)
            act, key = explore(agent.policy_params(state), obs, key)
            return state, window, act, key

        per_lane = over_lanes(update_and_act, lanes)

        def gather_update_and_act(
            state: Any, drawn: Any, window: Window, obs: Any, key: Any
        ) -> tuple[Any, Any, Any, Any]:
            # the minibatch gathered where the buffers live (on the device, only the indices crossed)
            return per_lane(state, gather(drawn), window, obs, key)

        self.update_and_act = jax.jit(gather_update_and_act, donate_argnums=(0, 2))
        self.explore = jax.jit(over_lanes(explore, lanes))
        self.greedy = jax.jit(lambda policy, obs: agent.greedy(policy, obs[None])[0])

        def probe(state: Any, obs: Any, key: Any) -> tuple[Any, Any]:
            key, sub = jax.random.split(key)
            p = agent.probe(state, obs[None], sub)
            return p._replace(
                **{f: getattr(p, f)[..., 0] for f in ("logp", "alpha", "q", "member", "member_logp")}, act=p.act[0]
            ), key

        self.probe = jax.jit(probe)
        self.lane_of = jax.jit(lambda tree, i: jax.tree.map(lambda x: x[i], tree))
