"""What the benchmark scripts (``bench/``) and report scripts (``scripts/``) share: the ``results/`` folder, result
files with the machine beside each figure, and the checkpoint they time."""

from __future__ import annotations

import json
import time
from pathlib import Path

from membot.machine import REPO, machine

RESULTS = REPO / "results"
STARTED = time.perf_counter()  # a benchmark script imports this module first: its wall time counts from here
__all__ = ["RESULTS", "benchmark_checkpoint", "machine", "ratio_text", "sweep_lstm_checkpoint", "write_result"]


def ratio_text(ratio: float, target: float) -> str:
    """A wall-time ratio as ``1.35x``, with a third decimal where two would round a miss onto ``target``."""
    return f"{ratio:.3f}x" if round(ratio, 2) <= target < ratio else f"{ratio:.2f}x"


def sweep_lstm_checkpoint() -> Path:
    """The cpu eval-dropout sweep's MEMBOT-LSTM (full history, 5,000 steps), which `make results-standard` trains."""
    from membot.evaluation.sweep import EvalDropoutConfig, checkpoint_dir

    cfg = EvalDropoutConfig(preset="cpu", work_dir=str(REPO / "outputs/eval_dropout/standard/cpu"))
    return checkpoint_dir(cfg, "membot_lstm_full")


def write_result(name: str, payload: dict, markdown: str) -> None:
    """``results/<name>.json`` and ``results/<name>.md`` (with the script's wall time); the Markdown is also printed."""
    wall = round(time.perf_counter() - STARTED, 1)
    payload = {**payload, "wall_time_s": wall}
    markdown = markdown.rstrip("\n") + f"\n\nWall time: {wall:.0f} s.\n"
    from membot.data.writing import write_text_atomic

    write_text_atomic(RESULTS / f"{name}.json", json.dumps(payload, indent=2) + "\n")
    write_text_atomic(RESULTS / f"{name}.md", markdown)
    print(markdown)


def benchmark_checkpoint(path: Path | None = None) -> Path:
    """The checkpoint a benchmark times: ``path``, else the cpu sweep's MEMBOT-LSTM, else (fresh clone) a quick
    one trained here; episode lengths, and so the timings, follow its success."""
    if path is not None:
        return path
    sweep = sweep_lstm_checkpoint()
    if (sweep / "config.json").is_file():
        return sweep
    from lerobot_policy_membot import MembotConfig

    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
    from membot.data.writing import default_root, holds_dataset
    from membot.evaluation.methods import PREV_ACTION
    from membot.protocols import METAWORLD_TASKS
    from membot.training.pretrain import PretrainConfig, pretrain

    repo = "local/membot_bench_eval"
    if not holds_dataset(default_root(repo)):
        collect_metaworld(CollectMetaWorldConfig(tasks=list(METAWORLD_TASKS), episodes=10, repo_id=repo))
    return pretrain(PretrainConfig(repo_id=repo, output_dir="outputs/bench_eval/train",
                                   policy=MembotConfig(observer="lstm", history="full", optimizer_lr=1e-3,
                                                       **PREV_ACTION),
                                   steps=500, batch_size=64, save_freq=500), resume=True)  # rerun: reuse it
