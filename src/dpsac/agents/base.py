"""What every agent is: the ``Agent`` protocol, and the ``Probe`` the bias diagnostic reads."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

if TYPE_CHECKING:  # the protocol is read before JAX may be imported (the registry names it)
    import jax

    from dpsac.config import Config
    from dpsac.envs import Spaces
    from dpsac.nets import MLP

    Array = jax.Array


class Probe(NamedTuple):
    """Acting as in training, seen by the estimation-bias diagnostic (``dpsac.bias``), for observations [B, D]."""

    act: Array  # [B, A] the executed action (TD3: the actor's, without exploration noise)
    logp: Array  # [B] its log pi(a|s), of the selected member (0 for TD3)
    alpha: Array  # [B] the selected member's temperature (0 for TD3)
    q: Array  # [M, B] every critic's Q_i(s, a)
    member: Array  # [B] int: which policy acted
    member_logp: Array  # [K, B] each member's log-prob of its own sample


class Agent(Protocol):
    cfg: Config
    spaces: Spaces
    k: int  # policy members: K for DP-SAC, 1 for SAC and TD3
    sparse_metrics: frozenset[str]  # metrics that are NaN on the updates where they do not apply

    def init(self, key: Array) -> Any: ...

    def update(self, state: Any, batch: dict[str, Array]) -> tuple[Any, dict[str, Array]]:
        """A pure gradient step: (state, minibatch) -> (state, metrics as arrays)."""
        ...

    def explore(self, policy: MLP, obs: Array, key: Array) -> Array:
        """Training-time actions [B, A] in [-1, 1] for observations [B, D], from the policy parameters."""
        ...

    def greedy(self, policy: MLP, obs: Array) -> Array:
        """Deterministic evaluation actions [B, A]."""
        ...

    def probe(self, state: Any, obs: Array, key: Array) -> Probe:
        """The training-time action for observations [B, D], with what the bias diagnostic records of it."""
        ...

    def policy_params(self, state: Any) -> MLP: ...
