"""Figures the end-to-end layer measures, appended to out/<kind>/figures.jsonl as it runs, for
the tables in docs/ (what a run measured, whatever its test then asserts)."""

from __future__ import annotations

import json
import time
from typing import Any

from tests.conftest import ROOT


def record_figure(kind: str, name: str, **values: Any) -> None:
    """One line: the figure's name, when, and its values."""
    path = ROOT / "out" / kind / "figures.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        f.write(json.dumps({"figure": name, "t": time.strftime("%Y-%m-%d %H:%M:%S"), **values}, default=str) + "\n")
