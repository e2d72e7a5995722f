"""Report sections of the identified (non-network) models that the thesis tabulates.

The physics model's parameters and fits stand beside Tables 4.2 and 4.3; a model without an
entry here gets a generic section (`identified_section`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from ...config import THESIS_FOSSEN_FIT
from ...models.fossen import format_fossen_tables
from ...models.metrics import format_fit
from ...models.registry import label


@dataclass(frozen=True)
class IdentifiedSection:
    heading: str  # report heading (without "## ")
    tables: Callable[[dict], str]  # summary -> markdown tables
    summary: Callable[[dict], str]  # summary -> one terminal line


def _fossen_line(s: dict) -> str:
    return ("fit train u/v/r = " + " / ".join(format_fit(s['fit_train'][k], ".1f") for k in "uvr")
            + f" (thesis {THESIS_FOSSEN_FIT['u']} / {THESIS_FOSSEN_FIT['v']} / {THESIS_FOSSEN_FIT['r']} %)")


SECTIONS = {
    "fossen": IdentifiedSection("Fossen identification (thesis 4.3, Tables 4.2 and 4.3)", format_fossen_tables,
                                _fossen_line),
}


def _generic_tables(summary: dict) -> str:
    rows = [(k, v) for k, v in summary.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if not rows:
        return ""
    return "| quantity | value |\n|---|---:|\n" + "".join(f"| {k} | {v:.6g} |\n" for k, v in rows)


def _generic_line(summary: dict) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in summary.items()
                     if isinstance(v, (int, float)) and not isinstance(v, bool)) or "identified"


def _reference_tables(summary: dict) -> str:
    if summary.get("available") is False:
        return f"Not available on this boat: {summary.get('note', 'no plant equations')}.\n"
    lines = [f"Not identified: {summary.get('source', 'the plant equations')}, read from the plant the data came from"
             + (f" (actuation latency {summary['latency_s']:g} s, {summary.get('input_states', 0)} command(s) in "
                f"flight as input states" if "latency_s" in summary else "")
             + (f"; rotor states replayed from the last {summary['history_steps']} thrusts)"
                if "history_steps" in summary and "latency_s" in summary else ")" if "latency_s" in summary else "")
             + ". Its NMPC is this NMPC's ceiling (same weights, same horizon); it is a reference row in every "
             "table and never counts in a comparison of models."]
    lines += [f"Not exact: {n}." for n in summary.get("notes", [])]
    return "\n".join(lines) + "\n"


def _reference_line(summary: dict) -> str:
    if summary.get("available") is False:
        return summary.get("note", "not available")
    return f"{summary.get('source', 'plant equations')}" + ("" if summary.get("exact", True) else " (not exact)")


def identified_section(name: str) -> IdentifiedSection:
    from ...models.registry import is_reference

    if is_reference(name):
        return IdentifiedSection(f"{label(name)}: the plant's own equations (a reference)", _reference_tables,
                                 _reference_line)
    return SECTIONS.get(name) or IdentifiedSection(f"{label(name)} identification", _generic_tables, _generic_line)
