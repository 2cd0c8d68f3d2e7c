"""Does the action error on recorded episodes rank policies as the simulator's success does? (make results-offline)

    python scripts/offline_vs_sim.py [--out results/eval_offline] [--work outputs/results_offline]
                                     [--methods membot_lstm_partial10 memoryless_encoder ...]

The demo's sweep (`membot eval-dropout --preset=demo`: MEMBOT-LSTM partial-10 and the memoryless policy with an MLP
encoder, trained on 30 demos of plate-slide and drawer-close, evaluated at iid p in {0.5, 0.75, 1.0}) gives each
checkpoint's success. Then `membot eval-offline` replays demos the checkpoints never saw through them at the same p:
50 scripted demos of each task are collected, and the last 20 of each (position sets 30-49 of MT1(task, seed=0), where
the training demos took sets 0-29) are replayed. The two measures are set side by side per method and p; nothing is
chosen on either. --methods trains and replays others of the sweep's methods too, on the same demos; with more than
two, every pair the simulator separates (Wilson intervals apart) is checked for the error ordering it the same way.
Writes {episodes.csv, summary.md, summary.json, fig_action_error.png} (eval-offline's) and
{beside_sim.md, beside_sim.json} to --out.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import pandas as pd

from membot.data.writing import holds_dataset, write_text_atomic
from membot.results import RESULTS, machine

ROOT = Path(__file__).resolve().parent.parent
HELD_OUT_FROM = 30  # the demo preset's demos per task: the replayed demos start after them
COLLECTED = 50  # demos per task collected for replaying: one per position set of MT1(task, seed=0)


def held_out_episodes(repo_id: str, root: Path, start: int) -> list[int]:
    """The dataset's episodes from the ``start``-th of each task on (episode k of a task runs on position set k)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    episodes = LeRobotDatasetMetadata(repo_id, root=root).episodes
    per_task: dict[str, list[int]] = {}
    for e, tasks in zip(episodes["episode_index"], episodes["tasks"], strict=True):
        per_task.setdefault(tasks[0], []).append(int(e))
    return sorted(e for eps in per_task.values() for e in sorted(eps)[start:])


def sim_success(sweep_out: Path) -> pd.DataFrame:
    """Success (%) per method and p from the sweep's episodes, pooled over tasks and seeds, with Wilson intervals."""
    from membot.evaluation.report import wilson

    episodes = pd.read_csv(sweep_out / "episodes.csv")
    rows = []
    for (method, p), g in episodes[episodes["mode"] == "iid"].groupby(["method", "p"]):
        k, n = int(g.success.sum()), len(g)
        low, high = wilson(k, n)
        rows.append({"method": method, "p": float(p), "episodes": n, "success": 100 * k / n, "low": 100 * low,
                     "high": 100 * high})
    return pd.DataFrame(rows)


def pair_agreement(sim: pd.DataFrame, offline: list[dict]) -> list[dict]:
    """Per p, every pair of methods whose simulator intervals are apart, and whether the one with the higher success
    has the lower error at every step (ties in the error count as not agreeing)."""
    off = {(s["checkpoint"], s["p"]): s["nmse"] for s in offline}
    rows = []
    for p, g in sim.groupby("p"):
        cells = list(g.itertuples())
        for i, a in enumerate(cells):
            for b in cells[i + 1:]:
                if a.low <= b.high and b.low <= a.high:
                    continue  # no difference in the simulator to agree with
                ahead, behind = (a, b) if a.success > b.success else (b, a)
                rows.append({"p": float(p), "ahead": ahead.method, "behind": behind.method,
                             "points": float(ahead.success - behind.success),
                             "agree": bool(off[ahead.method, p] < off[behind.method, p])})
    return rows


def rank_correlation(sim: pd.DataFrame, offline: list[dict]) -> dict[float, float | None]:
    """Per p, Spearman's rho between success and minus the error over the methods (None where either is constant)."""
    from scipy.stats import spearmanr

    off = {(s["checkpoint"], s["p"]): s["nmse"] for s in offline}
    out = {}
    for p, g in sim.groupby("p"):
        errors = [-off[m, p] for m in g.method]
        constant = g.success.nunique() < 2 or len(set(errors)) < 2
        out[float(p)] = None if constant else float(spearmanr(g.success, errors).statistic)
    return out


def _error(s: dict, key: str) -> str:
    return "-" if pd.isna(s[key]) else f"{s[key]:.3f} [{s[f'{key}_low']:.3f}-{s[f'{key}_high']:.3f}]"


def beside(sim: pd.DataFrame, offline: list[dict], meta: dict) -> str:
    off = {(s["checkpoint"], s["p"]): s for s in offline}
    several = sim.method.nunique() > 2
    lines = ["# Action error on recorded episodes beside the simulator's success "
             f"(`make {meta.get('target', 'results-offline')}`)\n",
             f"Command: `{meta['command']}`. Sweep: `{meta['sweep_command']}` ({meta['sweep_episodes']} test episodes "
             f"a cell, pooled over its tasks {', '.join(meta['tasks'])}). Replayed: {meta['replayed']} scripted demos "
             f"the checkpoints never saw (the last {COLLECTED - HELD_OUT_FROM} of {COLLECTED} per task). Machine: "
             f"{meta['machine']['cpu']}, {meta['machine']['cores']} cores; wall time {meta['wall_time_s'] / 60:.1f} "
             "min. Nothing was chosen on these numbers.\n",
             "| method | p | success in the simulator (%) [Wilson 95%] | action error, every step [95%] | "
             "action error, dropped steps [95%] |", "|---|---|---|---|---|"]
    for r in sim.sort_values(["method", "p"]).itertuples():
        s = off[r.method, r.p]
        lines.append(f"| {r.method} | {r.p} | {r.success:.0f} [{r.low:.0f}-{r.high:.0f}] | {_error(s, 'nmse')} | "
                     f"{_error(s, 'nmse_dropped')} |")
    lines += ["", "Action error: squared error over the dataset's action variance (1 = always acting the mean action), "
              "mean over the replayed episodes; open-loop, so it can only suggest, not measure, closed-loop success."]
    if several:  # the best against the worst says little among many: every separated pair is read below
        return "\n".join(lines + _pair_lines(sim, offline)) + "\n"
    lines += ["", "Agreement per p (the method with the higher success has the lower error at every step):"]
    for p, g in sim.groupby("p"):
        ahead, behind = g.sort_values("success").iloc[-1], g.sort_values("success").iloc[0]
        best_off = min(g.method, key=lambda m: off[m, p]["nmse"])
        gap = ahead.success - behind.success
        if gap == 0:
            lines.append(f"- p = {p}: the same success in the simulator, lowest error {best_off}: no ranking to agree "
                         "with")
            continue
        overlap = (" (their Wilson intervals overlap: no difference in the simulator)" if ahead.low <= behind.high
                   else "")
        lines.append(f"- p = {p}: highest success {ahead.method} ({gap:.0f} points ahead{overlap}), lowest error "
                     f"{best_off}: " + ("agree" if ahead.method == best_off else "disagree"))
    return "\n".join(lines) + "\n"


def _pair_lines(sim: pd.DataFrame, offline: list[dict]) -> list[str]:
    pairs, rho = pair_agreement(sim, offline), rank_correlation(sim, offline)
    lines = ["", "Every pair of methods the simulator separates (Wilson intervals apart), per p: does the one "
             "with the higher success have the lower error at every step?", "",
             "| p | pairs apart in the simulator | error orders them the same way | Spearman's rho (success, "
             "minus error) over the methods |", "|---|---|---|---|"]
    for p in sorted(rho):
        here = [r for r in pairs if r["p"] == p]
        agree = sum(r["agree"] for r in here)
        lines.append(f"| {p} | {len(here)} | {agree} of {len(here)} | "
                     + ("- (constant)" if rho[p] is None else f"{rho[p]:+.2f}") + " |")
    wrong = [r for r in pairs if not r["agree"]]
    return lines + ["", "Pairs the error orders the other way: " + ("none" if not wrong else "; ".join(
        f"p = {r['p']}: {r['ahead']} ahead of {r['behind']} by {r['points']:.0f} points" for r in wrong)) + "."]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=RESULTS / "eval_offline")
    # relative to the repository (make's working folder), so that the results record the checkpoints' paths as such
    parser.add_argument("--work", type=Path, default=Path("outputs") / "results_offline")
    parser.add_argument("--methods", nargs="+", default=None, help="the sweep's methods (default: the demo preset's)")
    parser.add_argument("--make-target", default="results-offline", help="the target the results name")
    parser.add_argument("--report-only", action="store_true", help="rewrite beside_sim.md from beside_sim.json")
    args = parser.parse_args()
    if args.report_only:
        saved = json.loads((args.out / "beside_sim.json").read_text())
        meta = {k: v for k, v in saved.items() if k not in ("sim", "offline", "pairs", "spearman")}
        write_text_atomic(args.out / "beside_sim.md", beside(pd.DataFrame(saved["sim"]), saved["offline"], meta))
        return

    from transfer import _shown  # scripts/transfer.py: a path as the result files record it

    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
    from membot.evaluation.offline import EvalOfflineConfig, run_eval_offline
    from membot.evaluation.sweep import EvalDropoutConfig, run_eval_dropout
    from membot.evaluation.sweep_training import checkpoint_dir

    start = time.perf_counter()
    sweep = EvalDropoutConfig(preset="demo", methods=args.methods, output_dir=str(args.work / "sweep"),
                              work_dir=str(args.work / "work"))
    sweep_command = (f"membot eval-dropout --preset=demo --output_dir={_shown(Path(sweep.output_dir))} "
                     f"--work_dir={_shown(Path(sweep.work_dir))}"
                     + ("" if args.methods is None else f" --methods=[{','.join(args.methods)}]"))
    sweep_out = run_eval_dropout(sweep, command=sweep_command)
    data = CollectMetaWorldConfig(tasks=list(sweep.tasks), episodes=COLLECTED, repo_id="local/offline_replay",
                                  root=str(args.work / "replay"), progress=True)
    if not holds_dataset(Path(data.root)):
        collect_metaworld(data)
    episodes = held_out_episodes(data.repo_id, Path(data.root), HELD_OUT_FROM)
    own_out = args.out.resolve() != (RESULTS / "eval_offline").resolve()
    command = ("python scripts/offline_vs_sim.py" + (f" --out {args.out}" if own_out else "")
               + ("" if args.work == Path("outputs") / "results_offline" else f" --work {args.work}")
               + ("" if args.methods is None else f" --methods {' '.join(args.methods)}")
               + ("" if args.make_target == "results-offline" else f" --make-target {args.make_target}"))
    offline = EvalOfflineConfig(checkpoints={m: str(checkpoint_dir(sweep, m)) for m in sweep.methods},
                                dataset_repo_id=data.repo_id, dataset_root=data.root, episodes=episodes,
                                obs_probs=list(sweep.obs_probs), output_dir=str(args.out))
    out = run_eval_offline(offline, command=command)
    summary = json.loads((out / "summary.json").read_text())["summary"]
    sim = sim_success(sweep_out)
    meta = {"command": command, "sweep_command": sweep_command, "tasks": list(sweep.tasks),
            "sweep_episodes": int(sim.episodes.iloc[0]), "replayed": len(episodes), "target": args.make_target,
            "machine": machine(),
            "wall_time_s": round(time.perf_counter() - start, 1)}
    extra = {} if sim.method.nunique() <= 2 else {
        "pairs": pair_agreement(sim, summary),
        "spearman": {str(p): r for p, r in rank_correlation(sim, summary).items()}}
    write_text_atomic(out / "beside_sim.json", json.dumps(
        {**meta, "sim": json.loads(sim.to_json(orient="records")), "offline": summary, **extra}, indent=1) + "\n")
    write_text_atomic(out / "beside_sim.md", beside(sim, summary, meta))
    print((out / "beside_sim.md").read_text())


if __name__ == "__main__":
    main()
