"""scripts/transfer.py's variants: beliefs of other pretraining seeds come as transfer_b<seed>, named only with
--belief-seeds, and adapt as the transfer variant does."""

import importlib.util
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).parents[1] / "scripts" / "transfer.py"
spec = importlib.util.spec_from_file_location("transfer", SCRIPT)
transfer = importlib.util.module_from_spec(spec)
sys.modules["transfer"] = transfer  # its dataclasses look their module up there
spec.loader.exec_module(transfer)


def test_belief_seed_variants_are_transfers_of_the_membot_architecture():
    assert transfer.transfers_of(["scratch", "transfer", "transfer_b1001", "memoryless", "transfer_finetune"]) == (
        "transfer", "transfer_b1001", "transfer_finetune")
    assert transfer.method_of("transfer_b1002") == transfer.method_of("transfer") == "membot_lstm_partial10"
    assert transfer.method_of("memoryless") == "memoryless_encoder"


def test_a_belief_seed_variant_without_its_seed_is_refused():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--variants", "transfer_b7", "scratch"], capture_output=True,
                          text=True)
    assert proc.returncode != 0 and "transfer_b<seed> comes with --belief-seeds <seed>" in proc.stderr
