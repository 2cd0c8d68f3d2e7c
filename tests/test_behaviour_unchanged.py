"""What a small sweep and short finetuning runs do is pinned: episode records, logs and parameters.

The reference (``tests/data/behaviour_reference.json``, one per CPU model: bitwise equality holds only on the same
kernels) was written by ``tests/behaviour_fingerprint.py``; a change that alters behaviour on purpose regenerates it
in a commit that says so.
"""

import json
from pathlib import Path

import pytest
from behaviour_fingerprint import cpu_keys, fingerprint

REFERENCE = Path(__file__).parent / "data" / "behaviour_reference.json"


def test_sweep_and_finetune_match_the_reference(tmp_path):
    references = json.loads(REFERENCE.read_text())["by_cpu"]
    keys = cpu_keys()
    cpu = next((k for k in keys if k in references), None)
    if cpu is None:
        pytest.skip(f"no behaviour reference for this CPU ({keys[0]!r}; the file has {sorted(references)}): "
                    "parameters are bitwise equal only on one CPU model's kernels. Add one from an unchanged commit: "
                    "python tests/behaviour_fingerprint.py --add tests/data/behaviour_reference.json")
    got = json.loads(json.dumps(fingerprint(tmp_path), sort_keys=True))
    want = references[cpu]
    assert got.keys() == want.keys()
    # a reference keyed by the name alone may come from another generation under that name
    hint = "" if cpu == keys[0] else (f" (keyed by name only; this machine is {keys[0]!r}: where only the last bits "
                                      "moved on an unchanged commit, add its own with --add)")
    for part in sorted(want):  # one part at a time, so a failure names what moved
        assert got[part] == want[part], f"{part} differs from the reference for {cpu!r}{hint}"
