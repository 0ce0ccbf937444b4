"""The layout of every chapter 3 table: which cells (jobs) feed which (row, column), and how.

Each :class:`Entry` is one printed cell of a thesis table: its row and column labels (the thesis's
own, so they key the thesis values in ``spacemarl/data/thesis_values_ch3.json``), the jobs it
reads (``cells``: name -> {override key: value}), and ``value(jobs) -> float`` computed once per
seed from those jobs. Rows named "group | metric" are grouped as in the thesis.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from spacemarl.report.collect import Job

Value = Callable[[dict[str, Job]], float]


@dataclass
class Entry:
    row: str
    column: str
    cells: dict[str, dict[str, object]]
    value: Value
    fmt: str = "{:.2f}"


@dataclass
class Table:
    name: str
    title: str
    entries: list[Entry]
    notes: list[str] = field(default_factory=list)
    figure: str = "bars"  # bars | curves


def _fe(metric: str, scale: float = 1.0) -> Value:
    return lambda jobs: jobs["x"].summary["final_eval"][metric] * scale


def _scaled(inner: Value, scale: float) -> Value:
    return lambda jobs: inner(jobs) * scale


def _at_m(m: int, metric: str, scale: float = 1.0, per_m: bool = False) -> Value:
    def f(jobs):
        ev = jobs["x"].summary["eval_n_agents"][str(m)]
        return ev[metric] * scale / (m if per_m else 1)
    return f


def _cls(cls: str, key: str, scale: float = 1.0) -> Value:
    return lambda jobs: jobs["x"].summary["detail"]["per_class"][cls][key] * scale


def _agent(i: int, key: str, scale: float = 1.0) -> Value:
    return lambda jobs: jobs["x"].summary["detail"]["per_agent"][i][key] * scale


def _pair(key: str) -> Value:
    return lambda jobs: jobs["x"].summary["detail"]["connectivity_pairs"][key]


def _fe_of(job: str, metric: str) -> Value:
    return lambda jobs: jobs[job].summary["final_eval"][metric]


# The unit of the thesis's ΔV (SPEC 6), noted under every table that prints a ΔV.
DELTA_V_NOTE = ("ΔV: ours in m/s (SPEC 6: sum of burn delta-v, thrust / mass x dt per non-null action), with "
                "burns_per_agent (non-null actions per agent and episode) beside it. The thesis says m/s (its "
                "ΔV-per-agent metric, section 3.7), but its numbers cannot follow from its stated burn of 1 N over "
                "a 30 s step (30 N s per burn: 0.19 m/s per episode would take a satellite of about 160 kg burning "
                "once, about 3 t at the ~20 burns its Table 3.6 counts); its Table 3.6 and A.3 columns (19-22, "
                "23-24) look like burn counts.")


# ---------------------------------------------------------------- Table 3.5 (eqs 3.11-3.12)
def improvement_per_scenario(hidden: dict, sharing: dict) -> dict[str, list[float]]:
    """Per-scenario values of the four metrics of thesis 3.7.5 (fractions; x100 for percent).

    ``hidden`` / ``sharing``: the ``eval_episodes.json`` rows of the hidden-goal and goal-sharing
    runs on the same scenarios (same evaluation seed; checked through the start-goal distances).

    * collisions: h_i - s_i, with h_i, s_i the number of collisions in scenario i (SPEC 6
      ``collision_events_per_agent``: contacts per agent; with two satellites and no obstacles,
      the number of contacts);
    * distance remaining (3.11): (h_final - s_final) / shortest path, finals = sum over the two
      satellites of the final distance to goal, shortest path = sum of the start-goal distances;
    * distance travelled (3.12): (h_sum - s_sum) / s_sum, sums of the distances travelled;
    * delta-v: (h_actions - s_actions) / s_actions, counts of non-zero control actions (fixed
      magnitude, so proportional to delta-v). Scenarios with s = 0 are left out (nan).
    """
    ha, sa = hidden["agents"], sharing["agents"]
    n = len(sa["start_goal_distance_m"])
    for i in range(n):
        if any(abs(x - y) > 1e-6 * max(1.0, abs(y)) for x, y in
               zip(ha["start_goal_distance_m"][i], sa["start_goal_distance_m"][i])):
            raise ValueError("the hidden and sharing runs were evaluated on different scenarios")
    out: dict[str, list[float]] = {"collisions": [], "distance_remaining": [], "distance_traveled": [], "delta_v": []}

    def ratio(a: float, b: float) -> float:
        return a / b if b > 0 else math.nan

    for i in range(n):
        out["collisions"].append(hidden["metrics"]["collision_events_per_agent"][i]
                                 - sharing["metrics"]["collision_events_per_agent"][i])
        shortest = sum(sa["start_goal_distance_m"][i])
        out["distance_remaining"].append(ratio(sum(ha["final_goal_distance_m"][i]) - sum(sa["final_goal_distance_m"][i]),
                                               shortest))
        s_sum = sum(sa["distance_m"][i])
        out["distance_traveled"].append(ratio(sum(ha["distance_m"][i]) - s_sum, s_sum))
        s_act = sum(sa["actions"][i])
        out["delta_v"].append(ratio(sum(ha["actions"][i]) - s_act, s_act))
    return out


def _nanstats(xs: list[float]) -> tuple[float, float]:
    v = [x for x in xs if not math.isnan(x)]
    if not v:
        return math.nan, math.nan
    mean = sum(v) / len(v)
    return mean, math.sqrt(sum((x - mean) ** 2 for x in v) / len(v))


def _improvement(metric: str, stat: str) -> Value:
    def f(jobs):
        per = improvement_per_scenario(jobs["hidden"].load_json("eval_episodes.json"),
                                       jobs["sharing"].load_json("eval_episodes.json"))
        mean, std = _nanstats(per[metric])
        return 100.0 * (mean if stat == "mean" else std)
    return f


# ---------------------------------------------------------------- the tables
def _table3_2() -> Table:
    rows = [("Reward/m", "reward", 1.0, True, "{:.2f}"), ("T", "episode_fraction", 1.0, False, "{:.2f}"),
            ("(# col)/m", "collisions_per_agent", 1.0, False, "{:.2f}"), ("S%", "success_rate", 100.0, False, "{:.0f}")]
    entries = [Entry(f"n={n} | {label}", f"m={m}", {"x": {"env.n_agents": n}}, _at_m(m, key, scale, per_m), fmt)
               for n in (3, 5) for label, key, scale, per_m, fmt in rows for m in (3, 5, 10)]
    return Table("table3_2", "Table 3.2: SpaceMARL trained with n satellites, tested with m (3 obstacles)", entries,
                 ["Reward/m: team reward per episode / m; T: SPEC 6 episode_fraction; (# col)/m: SPEC 6 "
                  "collisions_per_agent (collision-steps per agent); S%: success_rate (every agent ever reached)."])


INCLINATIONS = (0, 28, 45, 54, 63, 72, 81, 90)


def _table3_3() -> Table:
    rows = [("Average reward", _fe("reward"), "{:.2f}"), ("Reward Standard deviation", _fe("reward_std"), "{:.2f}"),
            ("Success Rates", _fe("success_rate", 100.0), "{:.0f}"), ("ΔV per agent", _fe("delta_v_per_agent_mps"), "{:.2f}"),
            ("Burns per agent (ours)", _fe("burns_per_agent"), "{:.1f}")]
    entries = [Entry(label, f"{i}°", {"x": {"env.inclination_deg": i}}, v, fmt) for label, v, fmt in rows
               for i in INCLINATIONS]
    return Table("table3_3", "Table 3.3: SpaceMARL with transfer from ground on cw_j2 by inclination "
                             "(3 agents, 3 obstacles, rendezvous)", entries,
                 ["Reward Standard deviation: std of the team reward over the evaluation episodes (ours: its "
                  "mean ± std over seeds).", DELTA_V_NOTE])


METHOD_COLUMNS = (("rmappo_global", "Global RMAPPO"), ("rmappo_local", "Local RMAPPO"), ("spacemarl", "Space MARL"))
SETUP_ROWS = (("rendezvous", "Rendezvous"), ("cluster", "Cluster Formation"), ("trailing", "Trailing Formation"))


def _table3_4() -> Table:
    rows = [("T", _fe("episode_fraction"), "{:.2f}"), ("S%", _fe("success_rate", 100.0), "{:.0f}"),
            ("ΔV per Agent", _fe("delta_v_per_agent_mps"), "{:.2f}"),
            ("Burns per Agent (ours)", _fe("burns_per_agent"), "{:.1f}"), ("Collisions", _fe("collisions_per_agent"), "{:.2f}"),
            ("Dist Traveled per Agent", _fe("distance_per_agent_m"), "{:.1f}")]
    entries = [Entry(f"{tl} | {label}", ml, {"x": {"setup": t, "method": m}}, v, fmt)
               for t, tl in SETUP_ROWS for label, v, fmt in rows for m, ml in METHOD_COLUMNS]
    return Table("table3_4", "Table 3.4: Global RMAPPO, Local RMAPPO and SpaceMARL on the three tasks "
                             "(rendezvous 3 agents / 3 obstacles, cluster 4 / 1, trailing 3 / 2)", entries,
                 ["Collisions: SPEC 6 collisions_per_agent; Dist Traveled per Agent in m.", DELTA_V_NOTE])


T35_COLUMNS = (("collisions", "Number of collisions"), ("distance_remaining", "Distance remaining to go"),
               ("distance_traveled", "Distance traveled"), ("delta_v", "ΔV"))


def _table3_5() -> Table:
    cells = {"hidden": {"env.goal_sharing": False}, "sharing": {"env.goal_sharing": True}}
    entries = [Entry(row, label, cells, _improvement(key, stat), "{:.1f}%")
               for row, stat in (("Average Improvement", "mean"), ("Standard Deviation", "std"))
               for key, label in T35_COLUMNS]
    entries += [Entry(f"Burns per agent, {name} (ours)", "ΔV", {name: sel}, _fe_of(name, "burns_per_agent"), "{:.1f}")
                for name, sel in cells.items()]
    return Table("table3_5", "Table 3.5: improvement through goal sharing (hidden minus sharing), 2 satellites "
                             "on crossing paths, fixed seeded scenario set", entries,
                 ["Per scenario i: collisions h_i - s_i (x100%); distance remaining (h_final - s_final) / "
                  "shortest path (eq 3.11); distance traveled (h_sum - s_sum) / s_sum (eq 3.12); ΔV (h - s) / s "
                  "on the counts of non-zero actions. Average / Standard Deviation are over the scenarios of "
                  "one seed; ours is their mean ± std over seeds (hidden and sharing runs paired by seed). "
                  "Burns per agent: SPEC 6 burns_per_agent of each run, the counts that ΔV compares.", DELTA_V_NOTE])


SIGMAS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def _table3_6() -> Table:
    rows = [("Average Reward", _fe("reward"), "{:.2f}"), ("Reward Std", _fe("reward_std"), "{:.2f}"),
            ("Success Rates", _fe("success_rate", 100.0), "{:.0f}"), ("ΔV per agent", _fe("burns_per_agent"), "{:.1f}"),
            ("ΔV per agent [m/s] (ours)", _fe("delta_v_per_agent_mps"), "{:.2f}")]
    entries = [Entry(label, f"{s}", {"x": {"env.noise_sigma": [s]}}, v, fmt) for label, v, fmt in rows for s in SIGMAS]
    return Table("table3_6", "Table 3.6: observation noise sigma on one of 3 satellites", entries,
                 ["ΔV per agent: the thesis's numbers (19-22) are counts of control actions per agent and episode "
                  "(its text: 'the number of control actions used throughout an episode on average for each agent'); "
                  "ours in that row are the same count (SPEC 6 burns_per_agent); the m/s value is in the extra row. "
                  "sigma in km (L).", DELTA_V_NOTE])


T37_SIGMAS = (1.0, 0.5, 0.1)


def _t37_col(typed: bool, s: float) -> str:
    return f"{'Different' if typed else 'Same'} Entity Types σ = {s:g}"


def _table3_7() -> Table:
    rows = [("Average Base Satellite Distance Traveled", _cls("clean", "distance_m", 1e-3), "{:.2f}"),
            ("Average Noise Satellite Distance Traveled", _cls("noisy", "distance_m", 1e-3), "{:.2f}"),
            ("Base Satellite Success Rate", _cls("clean", "reached", 100.0), "{:.2f}"),
            ("Noise Satellite Success Rate", _cls("noisy", "reached", 100.0), "{:.2f}"),
            ("Average Reward per Episode", _fe("reward"), "{:.2f}"),
            ("Average Connectivity of Base-Noise Satellites (ours)", _pair("clean-noisy"), "{:.2f}"),
            ("Average Connectivity of Base-Base Satellites (ours)", _pair("clean-clean"), "{:.2f}")]
    entries = [Entry(label, _t37_col(typed, s), {"x": {"env.noise_agent_type": typed, "env.noise_sigma": [s]}}, v, fmt)
               for label, v, fmt in rows for typed in (True, False) for s in T37_SIGMAS]
    return Table("table3_7", "Table 3.7: the noisy satellite typed `noise_agent` (Different) or `agent` (Same)",
                 entries,
                 ["Distances in km (the thesis's 1.2-2.3 fit km, not m); success rate of a class: share of its "
                  "satellites that ever reached their goal, in %. Connectivity rows (thesis text, no printed "
                  "values): share of steps two satellites of those classes share an edge."])


def _table_a3() -> Table:
    entries = [Entry("Success Rate", col, {"x": {}}, _agent(i, "reached", 100.0), "{:.0f}")
               for i, col in enumerate(("Satellite Noise σ1", "Satellite Noise σ2"))]
    entries += [Entry("Control Action per Episode", col, {"x": {}}, _agent(i, "actions"), "{:.1f}")
                for i, col in enumerate(("Satellite Noise σ1", "Satellite Noise σ2"))]
    entries += [Entry("Total | Average Reward per Episode", "Episode", {"x": {}}, _fe("reward"), "{:.2f}"),
                Entry("Total | Number Col per Episode", "Episode", {"x": {}}, _fe("collisions_per_agent"), "{:.2f}"),
                Entry("Total | Success Rate", "Episode", {"x": {}}, _fe("success_rate", 100.0), "{:.0f}"),
                Entry("Total | Burns per agent (ours)", "Episode", {"x": {}}, _fe("burns_per_agent"), "{:.1f}")]
    return Table("tableA_3", "Table A.3: two noisy satellites with different sigma (sigma1 < sigma2), rendezvous",
                 entries,
                 ["Satellite σ1 is agent 0, σ2 agent 1 (env.noise_sigma). Number Col per Episode: SPEC 6 "
                  "collisions_per_agent. Control Action per Episode: that satellite's non-null actions (burns) per "
                  "episode; Burns per agent: their mean over the team (SPEC 6 burns_per_agent).", DELTA_V_NOTE])


FIG_METHODS = (("spacemarl", "SpaceMARL"), ("spacemarl_transfer", "SpaceMARL (transfer)"),
               ("rmappo_global", "Global RMAPPO"), ("rmappo_local", "Local RMAPPO"), ("vdn", "VDN"),
               ("rmaddpg", "RMADDPG"), ("dgn", "DGN"), ("qmix", "QMIX"), ("matd3", "MATD3"))


def _fig3_3() -> Table:
    rows = [("Final reward", _fe("reward"), "{:.2f}"), ("S%", _fe("success_rate", 100.0), "{:.0f}"),
            ("T", _fe("episode_fraction"), "{:.2f}"), ("#col", _fe("collisions_per_agent"), "{:.2f}")]
    entries = [Entry(label, ml, {"x": {"method": m}}, v, fmt) for label, v, fmt in rows for m, ml in FIG_METHODS]
    return Table("fig3_3", "Figure 3.3: learning curves on cw rendezvous (3 agents, 3 obstacles); final evaluation",
                 entries, ["The thesis prints no numbers for Figure 3.3; the transfer curve is offset by its ground "
                           "pre-training frames, as in the thesis."], figure="curves")


# ---------------------------------------------------------------- chapter 4 (SPEC 7, env=async_satellite)
CH4_ROWS = (("f_comm", _fe("comm_frequency"), "{:.2f}"), ("T", _fe("episode_fraction"), "{:.2f}"),
            ("#col", _fe("collisions_per_agent"), "{:.2f}"), ("S%", _fe("success_rate", 100.0), "{:.0f}"))
CH4_NOTE = ("Chapter-4 metrics (SPEC 6/7): f_comm = comm_frequency (masked agent-agent edges over N(N-1) x steps), "
            "T = episode_fraction, #col = collisions_per_agent, S% = success_rate; the thesis reports no reward.")
# Table 4.2's methods: each baseline issue adds one (method config, thesis row label) entry here.
TABLE4_2_METHODS = (("gcs", "GCS"), ("asyncmappo", "asyncMAPPO"), ("maac", "MAAC"), ("transfqmix", "TransfQMix"),
                    ("cacom", "CACOM"), ("dgn", "DGN"), ("asynccomarl", "AsyncCoMARL"))  # the thesis's row order
REWARD_ROWS = (("repeated", "Repeated"), ("piecewise", "Piecewise"), ("single", "Single"),
               ("single_active", "Single + Active"))


def _table4_1() -> Table:
    rows = (("Communication Frequency (f_{comm})", _fe("comm_frequency"), "{:.2f}"),
            ("Success Rate (S%)", _fe("success_rate", 100.0), "{:.0f}"),
            ("Episode Completion (T)", _fe("episode_fraction"), "{:.2f}"),
            ("Average Collisions (#col)", _fe("collisions_per_agent"), "{:.2f}"))
    entries = [Entry(label, ml, {"x": {"method": m}}, v, fmt) for label, v, fmt in rows
               for m, ml in (("asynccomarl", "AsyncCoMARL"), ("spacemarl", "SpaceMARL"))]
    return Table("table4_1", "Table 4.1: AsyncCoMARL and the synchronous SpaceMARL in the async env (n = 3)", entries,
                 [CH4_NOTE, "SpaceMARL is the synchronous learner unchanged (SPEC 7): it stores every step of every "
                            "agent; the env ignores the actions of agents that are not acting."])


def _table4_2() -> Table:
    entries = [Entry(f"N = {n} | {ml}", label, {"x": {"method": m, "env.n_agents": n}}, v, fmt)
               for n in (3, 5, 7, 10) for m, ml in TABLE4_2_METHODS for label, v, fmt in CH4_ROWS]
    return Table("table4_2", "Table 4.2: the asynchronous methods on Cooperative Navigation, N = 3, 5, 7, 10", entries,
                 [CH4_NOTE, "f_comm is the env's graph for every method. GCS and CACOM also send their own messages, "
                            "logged per update in each cell's metrics.csv: GCS loss/dag_edge_fraction (action messages "
                            "the DAG passes) and loss/generator_pair_fraction (pairs its generator reads, the thesis's "
                            "1.0), CACOM loss/comm_frequency (links its gate keeps)."])


TABLE4_3_METHODS = (("maac_rover", "MAAC"), ("asyncmappo_rover", "asyncMAPPO"), ("transfqmix_rover", "TransfQMix"),
                    ("asynccomarl_rover", "AsyncCoMARL"))


def _table4_3() -> Table:
    rows = [r for r in CH4_ROWS if r[0] != "#col"]  # the task has no collisions (thesis 703)
    entries = [Entry(ml, label, {"x": {"method": m}}, v, fmt) for m, ml in TABLE4_3_METHODS for label, v, fmt in rows]
    return Table("table4_3", "Table 4.3: the asynchronous methods on Rover-Tower (4 rovers, 4 towers)", entries,
                 [CH4_NOTE, "f_comm on Rover-Tower: the rover-tower pair channels that pass (both members act) over "
                            "4 channels x steps. AsyncCoMARL and asyncMAPPO use one network for rovers and towers "
                            "(env.groups=single), MAAC one per class (thesis 714); TransfQMix's tokens are the pair "
                            "graph's nodes, as AsyncCoMARL's."])


def _pct_improvement(metric: str, lower_better: bool) -> Value:
    """100 (ours - MARL) / MARL, sign flipped where lower is better (Table 4.4)."""
    def f(jobs):
        ours = jobs["ours"].summary["final_eval"][metric]
        base = jobs["marl"].summary["final_eval"][metric]
        d = (base - ours) if lower_better else (ours - base)
        return 100.0 * d / base if base else math.nan
    return f


def _table4_4() -> Table:
    entries = []
    for k in (2, 3, 5):
        cells = {"ours": {"method": "asynccomarl", "env.max_active": k},
                 "marl": {"method": "asynccomarl_marl", "env.max_active": k}}
        entries += [Entry(str(k), "# col", cells, _pct_improvement("collisions_per_agent", True), "{:.1f}%"),
                    Entry(str(k), "S%", cells, _pct_improvement("success_rate", False), "{:.1f}%")]
        for m, ml in (("asynccomarl", "AsyncCoMARL"), ("asynccomarl_marl", "MARL")):  # the raw values (ours only)
            entries += [Entry(str(k), f"{ml} {label} (ours)", {"x": {"method": m, "env.max_active": k}}, v, fmt)
                        for label, v, fmt in CH4_ROWS if label in ("#col", "S%")]
    return Table("table4_4", "Table 4.4: percent improvement of AsyncCoMARL over the MARL variant without the graph "
                             "transformer (n = 10; rows: at most k agents active at a step)", entries,
                 [CH4_NOTE, "Percent improvement: 100 (MARL - ours) / MARL for #col, 100 (ours - MARL) / MARL for S%, "
                            "per seed; undefined where MARL's value is 0. Columns marked (ours) are the values behind them."])


def _table4_5() -> Table:
    entries = [Entry(rl, label, {"x": {"reward": r}}, v, fmt) for r, rl in REWARD_ROWS
               for label, v, fmt in CH4_ROWS if label != "f_comm"]
    entries += [Entry(rl, "f_comm (ours)", {"x": {"reward": r}}, CH4_ROWS[0][1], "{:.2f}") for r, rl in REWARD_ROWS]
    return Table("table4_5", "Table 4.5: AsyncCoMARL under the four reward structures of SPEC 7 (n = 3)", entries,
                 [CH4_NOTE, "Rows: repeated + team, piecewise (+5 then +0.5) + team, single + team, single + active "
                            "sharing (conf/reward/*.yaml)."])


TABLES: dict[str, Table] = {t.name: t for t in (_fig3_3(), _table3_2(), _table3_3(), _table3_4(), _table3_5(),
                                                 _table3_6(), _table3_7(), _table_a3(), _table4_1(), _table4_2(),
                                                 _table4_3(), _table4_4(), _table4_5())}
