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


def identified_section(name: str) -> IdentifiedSection:
    return SECTIONS.get(name) or IdentifiedSection(f"{label(name)} identification", _generic_tables, _generic_line)
