"""The machine a figure was measured on, recorded beside every benchmark and result file."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def cpu_fields(cpuinfo: str) -> dict[str, str]:
    """The first processor's fields in /proc/cpuinfo's text ("model name", "cpu family", "model", ...)."""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        if not line.strip():
            break  # the first processor's block ends
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def cpu_name(cpuinfo: str) -> str:
    """The first CPU's model name, with its family and model numbers where given: cloud machines report names as
    bare as "AMD EPYC", under which CPU generations that differ twofold in speed look alike."""
    fields = cpu_fields(cpuinfo)
    return with_family(fields.get("model name") or platform.processor(), fields)


def with_family(name: str, fields: dict[str, str]) -> str:
    """``name`` with the family and model numbers of ``cpu_fields``' output, where it has both."""
    if fields.get("cpu family") and fields.get("model"):
        return f"{name} (family {fields['cpu family']}, model {fields['model']})"
    return name


def machine() -> dict:
    import torch

    try:
        cpu = cpu_name(Path("/proc/cpuinfo").read_text())
    except OSError:
        cpu = platform.processor()
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=REPO).stdout.strip()
    except OSError:
        commit = ""
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "torch": str(torch.__version__),  # a TorchVersion, which would need torch to unpickle
        "torch_threads": torch.get_num_threads(),
        "platform": platform.platform(),
        "commit": commit,
    }
