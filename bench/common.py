"""Shared helpers for the benchmark scripts: the machine description and result writing."""

from __future__ import annotations

import json
from pathlib import Path

from membot.machine import machine

RESULTS = Path(__file__).resolve().parent.parent / "results"
__all__ = ["RESULTS", "machine", "write_result"]


def write_result(name: str, payload: dict, markdown: str) -> None:
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(payload, indent=2) + "\n")
    (RESULTS / f"{name}.md").write_text(markdown)
    print(markdown)
