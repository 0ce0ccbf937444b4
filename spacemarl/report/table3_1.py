"""Thesis Table 3.1, generated from the method configs: what each learner's satellites observe and
with how many others they must communicate at every step.

Read from ``conf/method/<name>.yaml`` (its ``/info_mode`` and ``/algorithm`` overrides), never typed in:
  info_mode global -> "Global" information, "Complete" communication (every agent needs the
                      positions of every other entity at every step);
  info_mode local  -> "Local", "None" (only the agent's own state and goal);
  info_mode graph  -> "Local", "Neighborhood" (own state and goal, plus what the agents within
                      the sensing radius send: the entity graph's edges, SPEC 4);
  an algorithm that does not learn (random) observes nothing and communicates with nobody.
``python -m spacemarl.run +experiment=table3_1`` prints it beside the thesis's and writes
report.md / report.csv into the run directory.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

from omegaconf import OmegaConf

from spacemarl.utils.io import atomic_write_text

INFO = {"global": ("Global", "Complete"), "local": ("Local", "None"), "graph": ("Local", "Neighborhood")}
COLUMNS = ("Information Mode", "Required Communication Between Satellites")
# Our method name -> the thesis's row label (methods the thesis's table does not list keep their own name).
THESIS_ROWS = {"rmappo_global": "Global RMAPPO", "rmappo_local": "Local RMAPPO", "vdn": "VDN", "rmaddpg": "RMADDPG",
               "dgn": "DGN", "spacemarl": "SpaceMARL", "spacemarl_transfer": "SpaceMARL (transfer)", "qmix": "QMIX",
               "matd3": "MATD3", "random": "Random"}


def method_overrides(path: Path) -> dict[str, str]:
    """The ``override /group: option`` entries of a method config, by group; a method that builds on
    another (a plain ``- <method>`` default, e.g. ``asynccomarl_rover``) starts from that one's."""
    out = {}
    for item in OmegaConf.to_container(OmegaConf.load(path)).get("defaults", []):
        if isinstance(item, dict):
            for k, v in item.items():
                out[k.replace("override ", "").strip().lstrip("/")] = str(v)
        elif item != "_self_":
            out = {**method_overrides(path.parent / f"{item}.yaml"), **out}
    return out


def rows(conf_dir: Path) -> list[dict[str, str]]:
    """One row per method config: method, algorithm, info_mode and the two Table 3.1 columns."""
    from spacemarl.algorithms import algorithm_entry
    out = []
    order = list(THESIS_ROWS)
    paths = sorted((conf_dir / "method").glob("*.yaml"), key=lambda p: (order.index(p.stem) if p.stem in order
                                                                        else len(order), p.stem))
    for path in paths:
        ov = method_overrides(path)
        info = ov.get("info_mode")
        if info not in INFO:
            raise ValueError(f"{path} sets no /info_mode override (got {info!r}); valid: {', '.join(INFO)}")
        mode, comm = INFO[info]
        if not algorithm_entry(ov.get("algorithm", ""))[0].trains:  # acts without looking: random
            mode, comm = "None (random actions)", "None"
        out.append({"method": path.stem, "label": THESIS_ROWS.get(path.stem, path.stem),
                    "algorithm": ov.get("algorithm", "?"), "info_mode": info, COLUMNS[0]: mode, COLUMNS[1]: comm})
    return out


def render(table: list[dict[str, str]], thesis: dict[str, dict[str, str]]) -> tuple[str, str]:
    """(markdown, csv) of ours beside the thesis's; a mismatch is marked."""
    md = ["# Table 3.1: information and communication of each method (from conf/method/*.yaml)", "",
          "Each cell: ours, then *the thesis's value* where the thesis lists the method.", "",
          "| method | algorithm | info_mode | " + " | ".join(COLUMNS) + " |", "|---|---|---|---|---|"]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["method", "row", "algorithm", "info_mode", "column", "ours", "thesis", "agrees"])
    for r in table:
        th = thesis.get(r["label"], {})
        cells = []
        for c in COLUMNS:
            t = th.get(c)
            mark = "" if t is None else (f" · *{t}*" if t == r[c] else f" · *{t}* (**differs**)")
            cells.append(r[c] + mark)
            w.writerow([r["method"], r["label"], r["algorithm"], r["info_mode"], c, r[c], t or "",
                        "" if t is None else str(t == r[c]).lower()])
        md.append(f"| {r['label']} | {r['algorithm']} | {r['info_mode']} | " + " | ".join(cells) + " |")
    missing = sorted(set(thesis) - {r["label"] for r in table})
    if missing:
        md += ["", f"Thesis rows with no method config here: {', '.join(missing)}"]
    return "\n".join(md) + "\n", buf.getvalue()


def write(run_dir: Path, conf_dir: Path | None = None) -> str:
    """Write report.md and report.csv into ``run_dir``; returns the markdown."""
    from spacemarl.report import thesis_values
    from spacemarl.run import CONF_DIR
    md, text = render(rows(Path(conf_dir or CONF_DIR)), thesis_values().get("table3_1", {}))
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / "report.md", md)
    atomic_write_text(run_dir / "report.csv", text)
    return md
