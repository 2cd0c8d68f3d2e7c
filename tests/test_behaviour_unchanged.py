"""What a small sweep and short finetuning runs do is pinned: episode records, logs and parameters.

The reference (``tests/data/behaviour_reference.json``) was written by ``tests/behaviour_fingerprint.py``; a change
that alters behaviour on purpose regenerates it in a commit that says so.
"""

import json
from pathlib import Path

from behaviour_fingerprint import fingerprint

REFERENCE = Path(__file__).parent / "data" / "behaviour_reference.json"


def test_sweep_and_finetune_match_the_reference(tmp_path):
    got = json.loads(json.dumps(fingerprint(tmp_path), sort_keys=True))
    want = json.loads(REFERENCE.read_text())
    assert got.keys() == want.keys()
    for part in sorted(want):  # one part at a time, so a failure names what moved
        assert got[part] == want[part], f"{part} differs from the reference"
