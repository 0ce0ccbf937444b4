"""Networks of SpaceMARL (graph actor-critic) and RMAPPO (MLP actor-critic), SPEC 5.

API shared by every actor and critic (:class:`~spacemarl.models.actor_critic.AgentNet`); one
network is applied to every agent (shared parameters). ``agents`` is ``td["agents"]`` of an
env tensordict (or a dict with the same keys): ``observation`` [*, N, obs_dim] and, for graph
models, ``node_features`` [*, N, E, 6], ``node_type`` [*, N, E], ``edge_mask`` [*, N, E],
``edge_dist`` [*, N, E].

* ``net.initial_state(batch_shape, n_agents) -> Tensor`` zeros [*batch_shape, N, net.state_size].
* ``net.step(agents, h, is_init) -> (out, h_new)``: agents batch [*, N]; h [*, N, S];
  is_init bool [*], [*, 1] or [*, N] (True: the episode starts at this step, state reset to 0
  before it is used). out [*, N, D]: actor logits (D = n_actions) or critic value (D = 1).
* ``net.sequence(agents, h0, is_init) -> (out, h_last)``: agents batch [*, T, N] (time right
  before the agent dim, e.g. [chunks, chunk_length, N]); h0 [*, N, S] the state before step 0;
  is_init [*, T], [*, T, 1] or [*, T, N]. out [*, T, N, D], h_last [*, N, S]. Equal to T
  calls of ``step``; the encoders/MLPs run on all steps at once, only the GRU loops over T.
* ``net.state_size`` (64), ``net.out_dim``; ``net(agents, h, is_init)`` is ``step``.

With ``recurrent=False`` the state is passed through unchanged (keep it for a uniform buffer).

``build_actor_critic(model_cfg, obs_dim, n_actions=5, n_agents=None) -> (actor, critic)``
builds the pair from a :class:`spacemarl.config.ModelConfig` (or any object / mapping with its
fields). ``n_agents`` is needed by the centralised MLP critic and by
``critic_global_state=True``.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from spacemarl.models.actor_critic import (AgentNet, GraphActor, GraphCritic, MLPActor, MLPCritic,
                                           RecurrentMLP, set_fast_paths)
from spacemarl.models.graph_encoder import GraphEncoder

MODEL_NAMES = ("graph", "mlp")
_DEFAULTS = {"name": "graph", "hidden": 64, "recurrent": True, "type_embed_dim": 3, "graph_hidden": 16,
             "graph_heads": 3, "graph_layers": 2, "graph_backend": "dense", "critic_global_state": False,
             "graph_encoder": "transformer", "actor_sharing": "shared", "critic_own_observation": False,
             "critic_uses_action": False, "feature_normalization": False}


def _field(cfg: Any, key: str) -> Any:
    if isinstance(cfg, Mapping):
        return cfg.get(key, _DEFAULTS[key])
    return getattr(cfg, key, _DEFAULTS[key])


def build_encoder(model_cfg: Any, node_features: int = 6, n_types: int = 4) -> GraphEncoder:
    """A GraphEncoder with the ``graph_*`` / ``type_embed_dim`` settings of ``model_cfg`` (``graph_encoder=mean``:
    the MLP over the neighbours' mean of Table 4.4's "MARL" variant)."""
    if _field(model_cfg, "graph_encoder") == "mean":
        from spacemarl.models.mean_encoder import MeanNeighbourEncoder
        return MeanNeighbourEncoder(node_features, n_types, _field(model_cfg, "graph_hidden"))
    return GraphEncoder(node_features=node_features, n_types=n_types, type_embed_dim=_field(model_cfg, "type_embed_dim"),
                        hidden=_field(model_cfg, "graph_hidden"), heads=_field(model_cfg, "graph_heads"),
                        layers=_field(model_cfg, "graph_layers"), backend=_field(model_cfg, "graph_backend"))


def build_actor_critic(model_cfg: Any, obs_dim: int, n_actions: int = 5, n_agents: int | None = None,
                       node_features: int = 6) -> tuple[AgentNet, AgentNet]:
    """(actor, critic) for ``model_cfg.name`` in {'graph', 'mlp'}.

    ``obs_dim``: width of ``("agents", "observation")`` (6 in graph/local mode, 6 + 2(E-1) global);
    ``node_features``: width of the graph's node features (the env's ``node_features`` entry).
    Graph: :class:`GraphActor` / :class:`GraphCritic`, each with its own :class:`GraphEncoder`.
    MLP: :class:`MLPActor` / :class:`MLPCritic` (centralised: needs ``n_agents``).
    """
    name, hidden, recurrent = _field(model_cfg, "name"), _field(model_cfg, "hidden"), _field(model_cfg, "recurrent")
    per_agent = None
    if _field(model_cfg, "actor_sharing") == "individual":
        if n_agents is None:
            raise ValueError("build_actor_critic(actor_sharing='individual') needs n_agents")
        per_agent = n_agents
    if name == "graph":
        actor = GraphActor(build_encoder(model_cfg, node_features), obs_dim, n_actions, hidden, recurrent, per_agent)
        critic = GraphCritic(build_encoder(model_cfg, node_features), hidden, recurrent,
                             _field(model_cfg, "critic_global_state"), obs_dim, n_agents,
                             _field(model_cfg, "critic_own_observation"), n_actions if _field(model_cfg, "critic_uses_action") else 0)
        return actor, critic
    if name == "mlp":
        if n_agents is None:
            raise ValueError("build_actor_critic(model.name='mlp') needs n_agents for the centralised critic")
        norm = _field(model_cfg, "feature_normalization")
        return (MLPActor(obs_dim, n_actions, hidden, recurrent, per_agent, norm),
                MLPCritic(obs_dim, n_agents, hidden, recurrent, norm))
    raise ValueError(f"model.name={name!r}; valid: {', '.join(MODEL_NAMES)}")


__all__ = ["GraphEncoder", "RecurrentMLP", "AgentNet", "GraphActor", "GraphCritic", "MLPActor", "MLPCritic",
           "build_actor_critic", "build_encoder", "set_fast_paths", "MODEL_NAMES"]
