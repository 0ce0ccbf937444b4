"""A report's cells: the thesis's printed values, which jobs a table entry selects, and each cell's
per-seed values and state (ok / partial / failed / incomplete / undefined / not run)."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from spacemarl.report.carry import MARK
from spacemarl.report.collect import Job
from spacemarl.report.tables import Entry

THESIS_VALUE_FILES = tuple(Path(__file__).resolve().parent.parent / "data" / f"thesis_values_ch{c}.json"
                           for c in (3, 4))


def thesis_values() -> dict:
    """The thesis's printed values, {table: {row: {column: text}}} (chapters 3 and 4)."""
    out: dict = {}
    for path in THESIS_VALUE_FILES:
        with open(path) as f:
            out.update({k: v for k, v in json.load(f).items() if k != "_source"})
    return out


def parse_printed(text: str | None) -> float:
    """'± 6.32' -> 6.32, '13.0%' -> 13.0, '98' -> 98.0; nan when absent."""
    if text is None:
        return math.nan
    try:
        return float(str(text).replace("±", "").replace("%", "").strip())
    except ValueError:
        return math.nan


def _norm(v):
    if isinstance(v, str):
        try:
            v = yaml.safe_load(v)
        except yaml.YAMLError:
            return v.strip().lower()
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)):
        return float(v)
    if isinstance(v, (list, tuple)):
        return tuple(_norm(x) for x in v)
    return str(v).strip().lower()


def _job_value(job: Job, key: str):
    ov = job.values
    if key in ov:
        return ov[key]
    node = job.config
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def matches(job: Job, selector: dict) -> bool:
    return all(_norm(_job_value(job, k)) == _norm(v) for k, v in selector.items())


@dataclass
class CellResult:
    entry: Entry
    values: list[float] = field(default_factory=list)
    seeds_ok: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # "seed 1: failed (...)"
    undefined: list[str] = field(default_factory=list)  # seeds whose value is undefined (nan: e.g. 0 / 0)
    incomplete: list[str] = field(default_factory=list)  # seeds whose jobs are still running or were interrupted
    expected: int = 0
    thesis: str | None = None
    carried_from: str = ""  # the published report this cell was carried over from (spacemarl.report.carry)
    carried_seeds: list[str] = field(default_factory=list)  # where only some seeds were: those seeds

    @property
    def state(self) -> str:
        if self.expected == 0:
            return "not run"
        if not self.values:
            if self.problems:
                return "failed"
            return "incomplete" if self.incomplete else "undefined"
        return "partial" if self.problems or self.incomplete else "ok"

    @property
    def mean(self) -> float:
        return sum(self.values) / len(self.values) if self.values else math.nan

    @property
    def std(self) -> float:
        v = self.values
        if len(v) < 2:
            return math.nan
        m = self.mean
        return math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))

    def text(self) -> str:
        if self.carried_seeds:
            many = "s" if len(self.carried_seeds) > 1 else ""
            return self._text() + f" (seed{many} {', '.join(self.carried_seeds)} {MARK})"
        return self._text() + (f" {MARK}" if self.carried_from else "")

    def _text(self) -> str:
        fmt = self.entry.fmt
        if self.state == "not run":
            return "not run"
        if self.state == "failed":
            return "**FAILED**"
        if self.state == "undefined":
            return "undefined"
        if self.state == "incomplete":
            return "incomplete"
        s = fmt.format(self.mean)
        if len(self.values) > 1:
            s += " ± " + fmt.format(self.std).rstrip("%")
        if self.undefined:
            s += f" ({len(self.values)} of {len(self.values) + len(self.undefined)} seeds defined)"
        if self.problems:
            s += f" ({len(self.values)}/{self.expected} seeds, **{len(self.problems)} FAILED**)"
        if self.incomplete:
            s += f" ({len(self.values)}/{self.expected} seeds, {len(self.incomplete)} incomplete)"
        return s


def evaluate_entry(entry: Entry, jobs: list[Job]) -> CellResult:
    res = CellResult(entry)
    chosen = {name: [j for j in jobs if matches(j, sel)] for name, sel in entry.cells.items()}
    seeds = sorted({j.seed for js in chosen.values() for j in js}, key=lambda s: (len(s), s))
    res.expected = len(seeds)
    for seed in seeds:
        per = {name: [j for j in js if j.seed == seed] for name, js in chosen.items()}
        not_ok = {name: js[-1].status if js else "missing" for name, js in per.items() if not js or not js[-1].ok}
        if not_ok:
            if set(not_ok.values()) == {"incomplete"}:  # no summary, no error yet: running or interrupted
                res.incomplete.append(seed)
            else:
                res.problems.append(f"seed {seed}: " + ", ".join(f"{n}: {st}" for n, st in not_ok.items()))
            continue
        try:
            value = float(entry.value({name: js[-1] for name, js in per.items()}))
        except Exception as e:  # noqa: BLE001 - a cell whose outputs lack a field is a failed cell, shown
            res.problems.append(f"seed {seed}: could not compute ({type(e).__name__}: {e})")
            continue
        if math.isnan(value):  # the table's own definition gives no value here (e.g. a ratio over 0)
            res.undefined.append(seed)
            continue
        res.values.append(value)
        res.seeds_ok.append(seed)
    return res


def _split_row(row: str) -> tuple[str, str]:
    return tuple(row.split(" | ", 1)) if " | " in row else ("", row)  # type: ignore[return-value]


def _ordered(items):
    return list(dict.fromkeys(items))
