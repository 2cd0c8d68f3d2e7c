"""How long the outages of a burst dropout setting get within one episode, and how success falls with them.

Why: a Partial-K observer's window holds no observed frame once an outage outlasts K steps, so K should exceed the
outages a setting makes over the task's horizon. Part one reads that off the mask process alone, at mask seeds no
evaluation uses; part two sets tuned runs' burst episodes against the longest outage their own masks held.

    python scripts/outage_lengths.py --runs RUN [RUN ...] --output=DIR
    python scripts/outage_lengths.py --horizon=500 --p=0.7 --mean_outage=8 --output=DIR   # the process alone

reads ``results/eval_dropout/RUN/episodes.csv`` (the horizon is the runs' longest episode) and writes
``DIR/outages.md`` and ``DIR/outages.json``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from membot.data.writing import write_json_atomic, write_text_atomic  # noqa: E402
from membot.dropout import DropoutConfig, episode_rng, sample_mask  # noqa: E402
from membot.evaluation.report import label, wilson  # noqa: E402
from membot.machine import machine  # noqa: E402
from membot.protocols import Protocol, get_protocol  # noqa: E402

# mask seeds of part one: past every evaluation seed's test (1000 + s) and validation (2000 + s) masks
PROCESS_MASK_SEED = 9000


def longest_outage(mask: np.ndarray) -> int:
    """The longest run of missing frames (False) in a mask."""
    best = run = 0
    for available in mask:
        run = 0 if available else run + 1
        best = max(best, run)
    return best


def episode_mask(cfg: DropoutConfig, protocol: Protocol, split: str, seed: int, episode: int,
                 frames: int) -> np.ndarray:
    """The first ``frames`` bits of evaluation seed ``seed``'s episode ``episode`` on ``split``: the mask the sweep's
    wrapper drew for it (its mask seed is the episode's position seed, ``eval_options``)."""
    return sample_mask(cfg, frames, episode_rng(protocol.eval_position_seed(seed, split), episode))


def process_table(cfg: DropoutConfig, horizon: int, episodes: int, windows: list[int]) -> dict:
    """The share of ``horizon``-step episodes whose longest outage outlasts each window, from the mask process."""
    longest = np.array([longest_outage(sample_mask(cfg, horizon, episode_rng(PROCESS_MASK_SEED, e)))
                        for e in range(episodes)])
    return {"episodes": episodes, "mask_seed": PROCESS_MASK_SEED, "median": float(np.median(longest)),
            "max": int(longest.max()), "outlasts": {str(k): float((longest > k).mean()) for k in windows}}


def run_bins(name: str, results: Path, cfg: DropoutConfig, windows: list[int]) -> tuple[pd.DataFrame, int]:
    """Success of a run's burst episodes at ``cfg.p`` per bin of the longest outage within the horizon (the mask's
    first ``horizon`` frames, the ones a full-length episode acts on, whether or not the episode lasted that long, so
    the bins do not depend on outcomes); also the horizon, the run's longest episode."""
    path = results / "eval_dropout" / name / "episodes.csv"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no episodes of run {name!r} (make its target first)")
    records = pd.read_csv(path)
    meta = json.loads((path.parent / "summary.json").read_text())["scale"]
    if float(meta["burst_mean_outage"]) != cfg.mean_outage:
        raise ValueError(f"{path}: run {name!r} has bursts of L = {meta['burst_mean_outage']}, not {cfg.mean_outage}")
    protocol = get_protocol(meta["protocol"])
    horizon = int(records["length"].max())
    burst = records[(records["mode"] == "burst") & np.isclose(records["p"], cfg.p)].copy()
    if burst.empty:
        raise ValueError(f"{path}: run {name!r} has no burst episodes at p = {cfg.p}")
    burst["longest"] = [longest_outage(episode_mask(cfg, protocol, meta["split"], s, e, horizon))
                        for s, e in zip(burst["seed"], burst["episode"], strict=True)]
    edges = [0, *windows, horizon]
    burst["bin"] = pd.cut(burst["longest"], edges, labels=[f"{a + 1}-{b}" for a, b in itertools.pairwise(edges)])
    rows = []
    for (method, bin_), cell in burst.groupby(["method", "bin"], observed=True):
        k, n = int(cell["success"].sum()), len(cell)
        low, high = wilson(k, n)
        rows.append({"run": name, "method": method, "longest_outage": str(bin_), "successes": k, "episodes": n,
                     "success": 100 * k / n, "low": 100 * low, "high": 100 * high})
    return pd.DataFrame(rows), horizon


def markdown(cfg: DropoutConfig, horizon: int, process: dict, bins: pd.DataFrame, command: str) -> str:
    windows = list(process["outlasts"])
    lines = [f"# Outage lengths under burst dropout (p = {cfg.p:g}, L = {cfg.mean_outage:g})", "",
             f"Command: `{command}`.", "",
             f"## The mask process over a {horizon}-step episode",
             "", f"{process['episodes']} masks at mask seed {process['mask_seed']} (no evaluation uses it): the "
             f"longest outage in an episode has median {process['median']:g} and maximum {process['max']} frames.",
             "", "| window K (frames) | " + " | ".join(windows) + " |", "|---|" + "---|" * len(windows),
             "| episodes whose longest outage outlasts K | "
             + " | ".join(f"{100 * process['outlasts'][k]:.1f}%" for k in windows) + " |", "",
             "## Success by the longest outage in the episode's mask", "",
             "Each run's burst episodes, binned by the longest outage in the first "
             f"{horizon} frames of its mask (the same whether the episode ended early or not); Wilson 95% intervals.",
             "", "| run | method | longest outage (frames) | success (%) [Wilson 95%] | episodes |",
             "|---|---|---|---|---|"]
    lines += [f"| `{r.run}` | {label(r.method)} | {r.longest_outage} | {r.success:.0f} [{r.low:.0f}-{r.high:.0f}] | "
              f"{r.episodes} |" for r in bins.itertuples()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="*", default=[], help="tuned runs under results/eval_dropout")
    parser.add_argument("--horizon", type=int, help="episode length in frames (default: the runs' longest episode)")
    parser.add_argument("--output", required=True)
    parser.add_argument("--results", default="results")
    parser.add_argument("--p", type=float, default=0.5)
    parser.add_argument("--mean_outage", type=float, default=5.0)
    parser.add_argument("--windows", type=int, nargs="+", default=[10, 20, 30])
    parser.add_argument("--process_episodes", type=int, default=2000)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    cfg = DropoutConfig(mode="burst", p=args.p, mean_outage=args.mean_outage)
    parts = [run_bins(name, Path(args.results), cfg, sorted(args.windows)) for name in args.runs]
    horizons = {h for _, h in parts} | ({args.horizon} if args.horizon else set())
    if len(horizons) != 1:
        raise ValueError(f"--horizon={args.horizon} and runs {args.runs} give horizons {sorted(horizons)}: one is "
                         "needed (give --horizon without runs, or runs of one horizon)")
    horizon = horizons.pop()
    bins = pd.concat([b for b, _ in parts], ignore_index=True) if parts else pd.DataFrame(
        columns=["run", "method", "longest_outage", "successes", "episodes", "success", "low", "high"])
    process = process_table(cfg, horizon, args.process_episodes, sorted(args.windows))
    command = "python scripts/outage_lengths.py " + shlex.join(argv if argv is not None else sys.argv[1:])
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "outages.md", markdown(cfg, horizon, process, bins, command))
    write_json_atomic(out / "outages.json", {
        "command": command, "runs": args.runs, "p": args.p, "mean_outage": args.mean_outage, "horizon": horizon,
        "process": process, "bins": json.loads(bins.to_json(orient="records")), "machine": machine(),
        "wall_time_s": round(time.perf_counter() - start, 1)})
    print(out / "outages.md")


if __name__ == "__main__":
    main()
