"""Thesis Figure 4.2: one agent's graph-transformer attention at three decision times of an episode.

``python -m spacemarl.evaluate checkpoint=RUN_DIR attention=fig.png [attention_agent=0] [seed=S]``
or ``python -m spacemarl.report.fig4_2 RUN_DIR [fig.png]`` (also the last step of
``+experiment=fig4_2``, which trains first).

One greedy evaluation episode (world 0 of the evaluation seed) of the checkpoint's own env. The
decision times of the agent (default agent 0) are the steps at which it is valid and active (every
step in a synchronous env, until it finishes in an async one); the figure shows the first, the
middle and the last of them (thesis: tau = 0, 6, 18). Each column is one of those times:

* top: the entities' positions (Hill frame, km), the agent's sensing circle, and the edges into the
  agent that its actor saw (after the activity masks), each drawn with a width proportional to its
  last-layer weight;
* bottom: the agent's attention over every other node, mean over the heads, one bar per UniMP
  layer (layer 1 = the first message-passing hop of the agent's own node, layer 2 = the readout,
  the weights that form its embedding). An agent without a neighbour receives no message (no
  self-loops: its own state enters only through the root term, SPEC 7), so its bars are all zero
  and the panel says so; the thesis's "equal weights" at tau = 0 is read as this.

The weights are :meth:`spacemarl.models.GraphEncoder.forward`'s ``return_attention`` export of the
actor's encoder, computed on the inputs the actor acted on.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import torch

from spacemarl.errors import ConfigError
from spacemarl.utils.io import atomic_write

FORMATS = (".png", ".pdf", ".svg")
FIGURE_NAME = "fig4_2.png"


def graph_actor(policy: Any, source: str):
    """The ``agents`` group's actor of ``policy`` when it has a graph encoder; else a clear error."""
    from spacemarl.models import GraphEncoder
    actors = getattr(policy, "actors", None) or {}
    for group, actor in actors.items():
        if isinstance(getattr(actor, "encoder", None), GraphEncoder):
            return group, actor
    kinds = ", ".join(f"{g}: {type(a).__name__}" for g, a in actors.items()) or type(policy).__name__
    raise ConfigError(f"attention needs a graph-encoder policy (model=graph); {source!r} has {kinds}")


def check_path(path: str) -> str:
    if Path(path).suffix.lower() not in FORMATS:
        raise ConfigError(f"attention={path!r}: the figure's file must end in one of {', '.join(FORMATS)}")
    return path


@torch.no_grad()
def record_episode(policy: Any, env: Any, agent: int = 0) -> dict[str, Any]:
    """One greedy episode in world 0 of ``env``; per step the positions (km), the agent's masked
    in-edges, its decision flag and its attention per layer (mean over heads) [L, E]."""
    from spacemarl.models.actor_critic import _graph_inputs, agent_masks
    group, actor = graph_actor(policy, "policy")
    n = env.n_agents
    if not 0 <= agent < n:
        raise ConfigError(f"attention_agent={agent} is not valid; choose one of 0..{n - 1} (the env has {n} agents)")
    td = env.reset()
    state = policy.initial_state(td)
    steps: list[dict[str, Any]] = []
    while True:
        agents = td.get(group)
        _, _, mask, _ = _graph_inputs(agents)
        _, att = actor.encoder(*_graph_inputs(agents), return_attention=True)
        live = agent_masks(agents)
        phys = env.physical_state()
        steps.append({
            "t": len(steps),
            "pos": torch.cat([phys["agent_pos"][0], phys["landmark_pos"][0], phys["obstacle_pos"][0]]).cpu(),
            "edges": mask[0].cpu(),  # [N, E] the graph the actor saw
            "decides": True if live is None else bool(live[0, agent]),
            "attention": torch.stack([a[0, agent].mean(0) for a in att]).cpu(),  # [L, E]
        })
        act, state = policy.act(td, state, True)
        for g in env.group_map:
            td.set((g, "action"), act.get((g, "action")))
        td = env.step(td).get("next")
        if bool(td.get("done").reshape(-1)[0]):
            break
    return {"steps": steps, "agent": agent, "n_agents": n, "n_landmarks": env.n_landmarks,
            "sensing_radius_km": float(env.cfg.sensing_radius_km), "goals_km": env.physical_state()["goal_pos"][0].cpu()}


def decision_times(rec: dict[str, Any]) -> list[int]:
    """Steps of the first, middle and last decision of the recorded agent (fewer when it decided less)."""
    dec = [s["t"] for s in rec["steps"] if s["decides"]]
    if not dec:
        raise RuntimeError(f"agent {rec['agent']} never decided in the recorded episode")
    picks = [dec[0], dec[len(dec) // 2], dec[-1]]
    return sorted(set(picks), key=picks.index)


def node_labels(rec: dict[str, Any], e: int) -> list[str]:
    n, g = rec["n_agents"], rec["n_landmarks"]
    return [f"a{j}" if j < n else f"g{j - n}" if j < n + g else f"o{j - n - g}" for j in range(e)]


def draw(path: str, rec: dict[str, Any], title: str = "") -> str:
    """Figure 4.2 of ``rec`` (from :func:`record_episode`) to ``path``, written atomically."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    check_path(path)
    k, n, g = rec["agent"], rec["n_agents"], rec["n_landmarks"]
    times = decision_times(rec)
    dec = [s["t"] for s in rec["steps"] if s["decides"]]
    colors = plt.get_cmap("tab10")
    e = rec["steps"][0]["pos"].shape[0]
    labels = node_labels(rec, e)
    others = [j for j in range(e) if j != k]
    n_layers = rec["steps"][0]["attention"].shape[0]
    fig, axes = plt.subplots(2, len(times), figsize=(4.6 * len(times), 8.4), squeeze=False,
                             gridspec_kw={"height_ratios": [1.25, 1]})
    try:
        for col, t in enumerate(times):
            s = rec["steps"][t]
            p, att, edges = s["pos"], s["attention"], s["edges"]
            ax = axes[0, col]
            ax.add_patch(Circle(p[k].tolist(), rec["sensing_radius_km"], fill=False, ls=":", color=colors(k % 10)))
            for i in range(n):  # the other agents' edges, faint
                if i == k:
                    continue
                for j in edges[i].nonzero().flatten().tolist():
                    ax.plot([p[j, 0], p[i, 0]], [p[j, 1], p[i, 1]], "-", color="0.7", lw=0.6, zorder=1)
            w = att[-1]
            for j in edges[k].nonzero().flatten().tolist():
                ax.plot([p[j, 0], p[k, 0]], [p[j, 1], p[k, 1]], "-", color="tab:red", alpha=0.8,
                        lw=0.8 + 6.0 * float(w[j]), zorder=2)
            ax.plot(rec["goals_km"][:, 0], rec["goals_km"][:, 1], "x", color="green", ms=7, zorder=2)
            for j in range(n, n + g):
                ax.plot(*p[j].tolist(), marker="*", ms=11, color="gold", mec="k", zorder=3)
            for j in range(n + g, e):
                ax.plot(*p[j].tolist(), marker="o", ms=8, color="dimgray", zorder=3)
            for i in range(n):
                ax.plot(*p[i].tolist(), marker="o", ms=11 if i == k else 8, color=colors(i % 10), mec="k", zorder=4)
                ax.annotate(str(i), p[i].tolist(), xytext=(4, 4), textcoords="offset points", fontsize=9)
            # each panel framed on its own scene (untrained agents can drift far from the goals)
            pts = torch.cat([p, rec["goals_km"].to(p.dtype)])
            mid = (pts.max(0).values + pts.min(0).values) / 2
            half = float((pts - mid).abs().max()) * 1.15 + rec["sensing_radius_km"]
            ax.set_xlim(float(mid[0]) - half, float(mid[0]) + half)
            ax.set_ylim(float(mid[1]) - half, float(mid[1]) + half)
            ax.set_aspect("equal")
            ax.set_xlabel("x radial [km]")
            if col == 0:
                ax.set_ylabel("y along-track [km]")
            ax.set_title(f"agent {k}: tau = {dec.index(t)} (step t = {t})")
            bx = axes[1, col]
            width = 0.8 / n_layers
            xs = torch.arange(len(others), dtype=torch.float64)
            for layer in range(n_layers):
                bx.bar((xs + (layer - (n_layers - 1) / 2) * width).tolist(), att[layer, others].tolist(), width,
                       label=f"layer {layer + 1}" + (" (readout)" if layer == n_layers - 1 else ""),
                       color=plt.get_cmap("Blues")(0.45 + 0.5 * (layer + 1) / n_layers))
            bx.set_xticks(xs.tolist(), [labels[j] for j in others], fontsize=8)
            bx.set_ylim(0, 1.05)
            bx.set_ylabel(f"attention of agent {k} (mean over heads)")
            if not bool(edges[k].any()):
                bx.text(0.5, 0.55, "no neighbour: no message\n(root term only: attends to itself)",
                        ha="center", transform=bx.transAxes, fontsize=9)
            if col == 0:
                bx.legend(fontsize=8, loc="upper right")
        fig.suptitle(title or f"Attention weights of agent {k} (figure 4.2)")
        fig.tight_layout()
        out = Path(path)
        atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=110, format=out.suffix.lstrip(".").lower()),
                     suffix=out.suffix)
    finally:
        plt.close(fig)
    return str(path)


def attention_figure(policy: Any, env_cfg: Any, path: str, seed: int, agent: int = 0, title: str = "") -> str:
    """Record one evaluation episode of ``policy`` in ``env_cfg`` (world 0 of ``seed``) and draw it."""
    from spacemarl.envs import build_env
    check_path(path)
    graph_actor(policy, "policy")
    env = build_env(env_cfg, num_envs=1, seed=seed)
    rec = record_episode(policy, env, agent)
    return draw(path, rec, title or default_title(env_cfg, agent))


def default_title(env_cfg: Any, agent: int) -> str:
    family = "async " if hasattr(env_cfg, "mu_max") else ""
    return f"Attention of agent {agent}, {family}{env_cfg.dynamics} {env_cfg.task}, N = {env_cfg.n_agents} (figure 4.2)"


def write(run_dir: str | Path, path: str | Path | None = None, agent: int = 0) -> str:
    """Figure 4.2 of the checkpoint in ``run_dir`` (default file ``run_dir/fig4_2.png``); with the default
    file, also ``fig4_2.md`` / ``.csv`` beside it (:func:`write_tables`, what the run's report wraps)."""
    from spacemarl.envs import build_env
    from spacemarl.evaluate import checkpoint_env, load_policy
    run_dir = Path(run_dir)
    ck_env = checkpoint_env(str(run_dir))
    policy, ck = load_policy(str(run_dir), ck_env)
    out = str(check_path(str(path or run_dir / FIGURE_NAME)))
    graph_actor(policy, str(run_dir))
    rec = record_episode(policy, build_env(ck_env, num_envs=1, seed=ck["config"]["eval_seed"]), agent)
    draw(out, rec, default_title(ck_env, agent))
    if path is None:
        write_tables(run_dir, rec)
    return out


def write_tables(run_dir: Path, rec: dict[str, Any]) -> None:
    """``fig4_2.csv`` (the attention weights at the figure's decision times: tau, step, layer, node, whether
    the node is a neighbour, weight)
    and ``fig4_2.md`` (the run's final evaluation and the readout layer's weights) into ``run_dir``."""
    import csv
    import io
    import json
    k, times = rec["agent"], decision_times(rec)
    dec = [s["t"] for s in rec["steps"] if s["decides"]]
    e = rec["steps"][0]["pos"].shape[0]
    labels = node_labels(rec, e)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["tau", "step", "layer", "node", "neighbour", "weight"])
    for t in times:
        s = rec["steps"][t]
        for layer in range(s["attention"].shape[0]):
            for j in range(e):
                if j != k:
                    w.writerow([dec.index(t), t, layer + 1, labels[j], int(bool(s["edges"][k, j])),
                                f"{float(s['attention'][layer, j]):.4f}"])
    atomic_write(run_dir / "fig4_2.csv", lambda tmp: Path(tmp).write_text(buf.getvalue()), suffix=".csv")
    lines = [f"Agent {k}'s attention at its first, middle and last decision of one greedy evaluation episode "
             f"(thesis: tau = 0, 6, 18); figure: fig4_2.png (report.png in the published report), every "
             "layer's weights: fig4_2.csv (report.csv).", ""]
    summary = run_dir / "summary.json"
    if summary.exists():
        s = json.loads(summary.read_text())
        ev = s.get("final_eval", {})
        keys = [m for m in ("success_rate", "episode_fraction", "collisions_per_agent", "comm_frequency") if m in ev]
        lines += [f"Trained policy ({s.get('algorithm', '?')}, {s.get('frames', '?')} frames), final greedy "
                  "evaluation:", "", "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys),
                  "| " + " | ".join(f"{float(ev[m]):.3f}" for m in keys) + " |", ""]
    others = [j for j in range(e) if j != k]
    lines += ["Readout-layer weights (mean over heads; a node that is no neighbour gets 0):", "",
              "| tau (step) | " + " | ".join(labels[j] for j in others) + " |", "|---|" + "---|" * len(others)]
    for t in times:
        att = rec["steps"][t]["attention"][-1]
        lines.append(f"| {dec.index(t)} ({t}) | " + " | ".join(f"{float(att[j]):.2f}" for j in others) + " |")
    atomic_write(run_dir / "fig4_2.md", lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"), suffix=".md")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (1, 2):
        print("usage: python -m spacemarl.report.fig4_2 RUN_DIR [FIGURE.png]", file=sys.stderr)
        return 2
    try:
        print(f"figure: {write(*argv)}")
    except ConfigError as e:
        print(f"spacemarl.report.fig4_2: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
