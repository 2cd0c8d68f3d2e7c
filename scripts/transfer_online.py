"""Online adaptation to held-out tasks: recurrent SAC (`membot finetune`) from the offline transfer runs' starts, the
pretrained belief frozen under a new head trained on N demos, against the same architecture trained from scratch on
the same demos (make results-transfer-online).

    python scripts/transfer_online.py [--tasks coffee-button-v3 ...] [--demos 3] [--env-steps 5000]
                                      [--evals 5] [--seeds 0 1 2] [--eval-episodes 20] [--p 0.5]

Starts: make results-transfer's offline runs at --demos demos (1000 steps at batch 64; the same run folders, trained
here when missing, as are the belief and the held-out demos):

  transfer  the tuned five-task belief, frozen, with the new task's input map and a new head
  scratch   the same architecture and settings from random initialisation
  new_head  no offline step: the belief itself with `membot finetune --policy.new_task=true`, whose new head (and
            input map, fitted on the N demos) learns online from the BC steps and SAC alone
  memoryless  make results-transfer's memoryless row: a memoryless policy with an MLP encoder (memoryless_encoder),
            from random initialisation on the same demos; it needs no belief, so a run of it alone (with scratch or
            not) trains none

Online, both run `membot finetune` as scripts/finetune_curves.py runs its sac_bc variant: UTD 0.5, 500 env steps
collected and 500 critic-only updates first, TD3+BC's anchor (`membot finetune`'s default weight), a BC step every 2
updates; the BC steps and the anchor see the same N demos (--demo_episodes) and nothing else. transfer and new_head keep
the belief frozen online as offline (--joint_encoder=false: the head and the critics learn); scratch and memoryless
train every part.
Training episodes run at iid p = --p on the training positions (MT1 seed 0 + s). Each start is evaluated before
finetuning (env step 0) and --evals times during it on the test split (positions MT1(task, seed 1000), deterministic
actions, iid dropout at --p, masks by episode). Nothing is chosen on these cells: the SAC settings are
finetune_curves'.

Sample efficiency (when scratch runs): the env steps each start needs to reach 90% of the from-scratch plateau
(scratch's best evaluation, pooled over seeds), and the ratio scratch / transfer. Runs resume from their checkpoints
under --work-dir.
Writes {curves.csv, summary.md, summary.json, fig_transfer_online.png} to --out (results/transfer_online).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import pandas as pd

from membot.data.writing import savefig_atomic, write_text_atomic
from membot.finetune import FinetuneConfig, finished_env_steps
from membot.results import RESULTS, machine

ROOT = Path(__file__).resolve().parent.parent
VARIANTS = ("transfer", "scratch", "new_head", "memoryless")
BELIEF_VARIANTS = ("transfer", "new_head")  # the starts that need the pretrained belief
DEFAULT_VARIANTS = ("transfer", "scratch", "new_head")
DEFAULT_OUT = RESULTS / "transfer_online"
ANCHOR = FinetuneConfig.actor_bc_weight
OFFLINE_STEPS = 1000  # make results-transfer's --steps: the starts are its runs
TARGET_P = 0.5  # the sample-efficiency target is set at this p; at others it asks for the curves only


def start_dir(work: Path, variant: str, task: str, n: int, seed: int) -> Path:
    """scripts/transfer.py's run folder for this start (its offline training under train/)."""
    return work / task / f"n{n}" / f"{variant}_s{seed}"


def online_dir(run: Path, p: float) -> Path:
    """Where a start's online run at ``p`` keeps its checkpoints and log."""
    return run / f"online_p{p:.2f}"


def job(args: tuple) -> list[dict]:
    """Train (or reuse) one offline start, finetune it online and return its evaluations, env step 0 first; its env
    steps go to its slot of the runner's counts."""
    import torch
    import transfer

    from membot.dropout import DropoutConfig
    from membot.finetune import FinetuneEnv, PolicySource, finetune_curve

    variant, task, n, seed, settings, pretrained, work, env_steps, evals, eval_episodes, p, counts, slot = args
    torch.set_num_threads(1)
    run = start_dir(work, variant, task, n, seed)
    episodes = transfer.task_episodes(task)[:n]
    if variant == "new_head":
        start = pretrained
    else:
        start = transfer.train(variant, task, episodes, seed, OFFLINE_STEPS, settings, pretrained, run / "train")
    repo_id, root = transfer.held_out_data(task)
    out = online_dir(run, p)
    cfg = FinetuneConfig(policy=PolicySource(str(start), new_task=variant == "new_head"),
                         env=FinetuneEnv(task=task, dropout=DropoutConfig(p=p)),
                         output_dir=str(out), demo_repo_id=repo_id, demo_root=str(root), demo_episodes=episodes,
                         total_env_steps=env_steps, learning_starts=min(500, env_steps // 4), actor_starts=500,
                         utd=0.5, actor_bc_weight=ANCHOR, joint_encoder=variant not in BELIEF_VARIANTS, seed=seed,
                         eval_every=max(1, env_steps // evals), eval_episodes=eval_episodes,
                         save_every=max(1, env_steps // evals), resume=True, progress=False)
    curve, speed = finetune_curve(cfg, evaluate_start=variant != "new_head",  # new_head's start is made online
                                  counts=counts, slot=slot)
    key = {"variant": variant, "task": task, "demos": n, "seed": seed, "p": p}
    return [{**key, **r} for r in curve] + [{**key, "speed": True, **speed}]


def pooled(curves: pd.DataFrame, eval_episodes: int) -> pd.DataFrame:
    """Success (%) pooled over seeds at each evaluation, with its Wilson 95% interval, the seeds' std (points) and
    each seed's; ``curves`` holds finetune's success fractions."""
    from membot.evaluation.report import wilson

    rows = []
    for (task, variant, steps), g in curves.groupby(["task", "variant", "env_steps"]):
        k = int(round((g.success * eval_episodes).sum()))  # finetune logs success as a fraction
        n = eval_episodes * len(g)
        low, high = wilson(k, n)
        rows.append({"task": task, "variant": variant, "env_steps": int(steps), "seeds": len(g),
                     "success": 100 * k / n, "low": 100 * low, "high": 100 * high,
                     "std": 100 * float(g.success.std(ddof=0)),
                     "per_seed": [100 * float(s) for s in g.sort_values("seed").success]})
    return pd.DataFrame(rows)


def efficiency(cells: pd.DataFrame, task: str, variants=DEFAULT_VARIANTS) -> dict:
    """Env steps each start needs to reach 90% of the from-scratch plateau (its best pooled evaluation), and the ratio
    scratch / start for the others: None where one never reaches the bar, inf where a start is at the bar before
    any env step and scratch is not."""
    from transfer import first_at_bar

    rate = {v: cells[(cells.task == task) & (cells.variant == v)].set_index("env_steps")["success"].sort_index()
            for v in variants}
    bar = 0.9 * rate["scratch"].max()
    need = {v: first_at_bar(r, bar) for v, r in rate.items()}
    ratios = {}
    for v in variants:
        if v == "scratch":
            continue
        if need["scratch"] is None or need[v] is None:
            ratios[v] = None
        elif need[v] == 0:
            ratios[v] = float("inf") if need["scratch"] > 0 else 1.0
        else:
            ratios[v] = need["scratch"] / need[v]
    return {"task": task, "scratch_plateau": float(rate["scratch"].max()), "bar": bar, "env_steps_needed": need,
            "ratios": ratios}


def tasks_at_target(eff: list[dict], v: str) -> tuple[list[str], int]:
    """The held-out tasks on which start ``v`` meets the issue's ratio (>= 2x, or at the bar from the start while
    scratch is not), and on how many tasks ``v`` ran."""
    ran = [e for e in eff if v in e["ratios"]]
    return [e["task"] for e in ran if e["ratios"][v] is not None and e["ratios"][v] >= 2], len(ran)


def starts_on(meta: dict, task: str) -> list[str]:
    """The starts run on ``task``: every --variants one, but transfer only on --transfer-tasks."""
    return [v for v in meta["variants"] if v != "transfer" or task in meta.get("transfer_tasks", meta["tasks"])]


def _ratio(e: dict, v: str) -> str:
    r = e["ratios"][v]
    if r is None:  # the cell already says the start never reaches the bar
        return "n/a"
    if r == float("inf"):
        return "at the bar from the start"
    if e["env_steps_needed"]["scratch"] == 0:
        return "0x: scratch is at the bar from the start"
    return f"{r:.2g}x"


def _transfer_only(meta: dict) -> str:
    tasks = meta.get("transfer_tasks", meta["tasks"])
    return "" if set(tasks) >= set(meta["tasks"]) else f" (transfer runs online on {', '.join(tasks)} only)"


COLORS = {"transfer": "tab:blue", "scratch": "tab:gray", "new_head": "tab:green", "memoryless": "tab:orange"}


def _starts_text(meta: dict) -> str:
    """What each start of the run is, in the summary's words."""
    variants, n = meta["variants"], meta["demos"]
    settings = meta["settings"]
    parts = []
    if meta["pretrained"] is not None:
        parts.append(f"Belief: `{meta['pretrained']}` ({settings['candidate']}, pretrained on "
                     f"{', '.join(settings['pretraining_tasks'])}). Starts: transfer and scratch are make "
                     f"results-transfer's offline runs at N = {n} demos ({OFFLINE_STEPS} steps at batch 64): the "
                     "belief frozen with the task's input map and a new head, and the same architecture and settings "
                     "from random initialisation; new_head is the belief with `--policy.new_task=true`, its head "
                     f"learning online only{_transfer_only(meta)}.")
    else:
        parts.append(f"No belief: every start here is trained from random initialisation, at the settings of "
                     f"{settings['candidate']} (the tuned belief's, pretrained on "
                     f"{', '.join(settings['pretraining_tasks'])}).")
    if "memoryless" in variants:
        parts.append(f"memoryless is make results-transfer's offline memoryless run at N = {n} demos ({OFFLINE_STEPS} "
                     "steps at batch 64): a memoryless policy with an MLP encoder (memoryless_encoder: the current "
                     "frame only, zeroed when it is dropped).")
    return " ".join(parts)


def _frozen_text(variants) -> str:
    frozen = [v for v in variants if v in BELIEF_VARIANTS]
    trained = [v for v in variants if v not in BELIEF_VARIANTS]
    return ", ".join(
        ([f"the belief stays frozen (--joint_encoder=false) for {' and '.join(frozen)}"] if frozen else [])
        + ([f"{' and '.join(trained)} {'trains' if len(trained) == 1 else 'train'} every part"] if trained else [])
    ) + "."


def target_reading(meta: dict) -> str:
    """How a run's ratios stand to the issue's target: ``target`` (its p, on the tasks it counts on), ``other_tasks``
    (its p, other tasks) or ``no_target`` (another p)."""
    if meta["p"] != meta["target_p"]:
        return "no_target"
    return "target" if set(meta["tasks"]) <= set(meta["target_tasks"]) else "other_tasks"


def _efficiency_lines(eff: list[dict], meta: dict, others: list[str], met: dict) -> list[str]:
    reading, target_p = target_reading(meta), meta["target_p"]
    lines = ["", "Sample efficiency: env steps to reach 90% of the from-scratch plateau (scratch's best pooled "
              f"evaluation); the issue's target is a ratio scratch / transfer >= 2 at p = {target_p}"
              + {"target": "", "no_target": f", so at p = {meta['p']} the ratios are read with no target",
                 "other_tasks": ", counted on the first four held-out tasks, so on these the ratios are read with no "
                                "target"}[reading] + ".\n",
              "| task | scratch plateau | bar | scratch needs | " + " | ".join(f"{v} needs (ratio)" for v in others)
              + " |", "|---|---|---|---|" + "---|" * len(others)]
    for e in eff:
        need = e["env_steps_needed"]
        lines.append(f"| {e['task']} | {e['scratch_plateau']:.0f}% | {e['bar']:.0f}% | "
                     + " | ".join("-" if v not in need else ("not reached" if need[v] is None else f"{need[v]:,}")
                                  + ("" if v == "scratch" else f" ({_ratio(e, v)})") for v in ("scratch", *others))
                     + " |")  # "-": a start not run on this task (--transfer-tasks)
    asks = {"target": "the target asks for at least three", "no_target": f"no target at p = {meta['p']}",
            "other_tasks": "the target counts on the first four, not on these"}[reading]
    lines += ["", f"Tasks with a ratio >= 2 ({asks}): " + "; ".join(
        f"{v} {len(t)} of {n}" + (f" ({', '.join(t)})" if t else "") for v, (t, n) in met.items()) + "."]
    return lines


def report(curves: pd.DataFrame, speed: list[dict], meta: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = tuple(meta["variants"])
    others = [v for v in variants if v != "scratch"]
    cells = pooled(curves, meta["eval_episodes"])
    eff = [efficiency(cells, t, starts_on(meta, t)) for t in meta["tasks"]] if "scratch" in variants else []
    met = {v: tasks_at_target(eff, v) for v in others} if eff else {}
    steps = sorted(cells.env_steps.unique())
    lines = [f"# Online adaptation to held-out tasks (`make {meta.get('target', 'results-transfer-online')}`)\n",
             f"Command: `{meta['command']}`. {_starts_text(meta)} Online: `membot finetune` for "
             f"{meta['env_steps']:,} env steps a "
             f"run, training episodes at iid p = {meta['p']}, UTD 0.5, 500 critic-only updates first, TD3+BC's "
             f"anchor (weight {ANCHOR}), "
             f"BC steps on the same {meta['demos']} demos; {_frozen_text(variants)} Seeds {meta['seeds']}; each "
             f"evaluation is "
             f"{meta['eval_episodes']} test episodes (MT1 seed 1000, deterministic actions, iid p = {meta['p']}); env "
             f"step 0 is the offline start. Machine: {meta['machine']['cpu']}, {meta['machine']['cores']} cores; wall "
             f"time {meta['wall_time_s'] / 60:.1f} min (runs already in the work dir are reused). Nothing was chosen "
             "on these cells.\n",
             "Success (%) [Wilson 95%] pooled over seeds, (each seed's), at each evaluation (env steps):\n",
             "| task | start | " + " | ".join(f"{s:,}" for s in steps) + " |", "|---|---|" + "---|" * len(steps)]
    for task in meta["tasks"]:
        for v in starts_on(meta, task):
            row = cells[(cells.task == task) & (cells.variant == v)].set_index("env_steps")
            lines.append(f"| {task} | {v} | " + " | ".join(
                f"{row.loc[s, 'success']:.0f} [{row.loc[s, 'low']:.0f}-{row.loc[s, 'high']:.0f}] "
                f"({'/'.join(f'{x:.0f}' for x in row.loc[s, 'per_seed'])})" if s in row.index else "-"
                for s in steps) + " |")
    if "scratch" not in variants:
        lines += ["", "No scratch start ran here, so no env-step ratio is read."]
    else:
        lines += _efficiency_lines(eff, meta, others, met)
    rates = [r["env_steps"] / r["seconds"] for r in speed if r["seconds"] > 0]
    if rates:
        lines += ["", f"Finetuning time from the runs' own logs: {sum(r['seconds'] for r in speed) / 60:.0f} min over "
                  f"{len(speed)} runs, {min(rates):.1f}-{max(rates):.1f} env steps/s a run (updates included; wall "
                  "clock, so other jobs on the machine slow it)."]
    write_text_atomic(out / "summary.md", "\n".join(lines) + "\n")
    write_text_atomic(out / "summary.json", json.dumps(
        {**meta, **({"target_reading": target_reading(meta)} if eff else {}),  # a ratio to read: scratch ran
         "cells": json.loads(cells.to_json(orient="records")), "efficiency": eff, "speed": speed,
         "at_target": {v: {"tasks": t, "of": n} for v, (t, n) in met.items()}}, indent=1) + "\n")
    cols = min(4, len(meta["tasks"]))  # four panels a row
    rows = -(-len(meta["tasks"]) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.2 * rows), squeeze=False)
    for ax in axes.flat[len(meta["tasks"]):]:
        ax.set_visible(False)
    for ax, task in zip(axes.flat, meta["tasks"], strict=False):
        for v in starts_on(meta, task):
            row = cells[(cells.task == task) & (cells.variant == v)].sort_values("env_steps")
            ax.plot(row.env_steps, row.success, marker="o", color=COLORS[v], label=v)
            ax.fill_between(row.env_steps, row.low, row.high, color=COLORS[v], alpha=0.15)
        ax.set(title=task, xlabel="env steps online", ylabel=f"success at p = {meta['p']} (%)", ylim=(-3, 103))
        ax.legend(fontsize=8)
    fig.tight_layout()
    savefig_atomic(fig, out / "fig_transfer_online.png", dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=None, help="held-out tasks (default: scripts/transfer.py's four)")
    parser.add_argument("--demos", type=int, default=3, help="N: the offline starts' demos, and the online BC data")
    parser.add_argument("--env-steps", type=int, default=5000)
    parser.add_argument("--evals", type=int, default=5, help="evaluations during each run")
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="offline and online seeds")
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(DEFAULT_VARIANTS))
    parser.add_argument("--transfer-tasks", nargs="+", default=None,
                        help="the tasks on which the transfer start runs online too (default: every --tasks one)")
    parser.add_argument("--p", type=float, default=0.5, help="iid observation probability, online and in evaluation")
    parser.add_argument("--candidate", default=None, help="the belief's tuning candidate, as scripts/transfer.py's")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--work-dir", type=Path, default=ROOT / "outputs" / "transfer",
                        help="make results-transfer's work folder, whose offline runs are the starts")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--make-target", default="results-transfer-online", help="the target the summary names")
    parser.add_argument("--report-only", action="store_true", help="rewrite the tables and plot from curves.csv")
    args = parser.parse_args()
    if args.report_only:
        import transfer

        saved = json.loads((args.out / "summary.json").read_text())
        # summaries written before the target's fields were recorded all ran on the first four tasks
        derived = ("cells", "efficiency", "at_target", "speed", "target_reading")
        meta = {k: v for k, v in saved.items() if k not in derived}
        meta.setdefault("target_p", TARGET_P)
        meta.setdefault("target_tasks", list(transfer.HELD_OUT))
        report(pd.read_csv(args.out / "curves.csv"), saved["speed"], meta, args.out)
        return
    import transfer

    from membot.parallel import counted_bar, job_runner

    args.tasks = args.tasks or list(transfer.HELD_OUT)
    args.transfer_tasks = args.transfer_tasks or args.tasks
    if not set(args.transfer_tasks) <= set(args.tasks):
        raise SystemExit(f"--transfer-tasks {args.transfer_tasks} must be among --tasks {args.tasks}")

    start = time.perf_counter()
    transfer.ensure_held_out_data(args.tasks)
    if set(args.variants) & set(BELIEF_VARIANTS):
        pretrained, settings = transfer.pretrained_checkpoint("tuned5", args.work_dir, args.candidate)
    else:  # only starts from random initialisation: no belief to train
        pretrained, settings = None, transfer.tuned_settings("tuned5", args.candidate)
    starts = [(v, t, s) for t in args.tasks for s in args.seeds for v in args.variants
              if v != "transfer" or t in args.transfer_tasks]
    results = []
    with job_runner("process", args.workers, slots=len(starts)) as runner, \
            counted_bar(runner, args.env_steps * len(starts), f"online {len(starts)} runs", "step", True) as counts:
        jobs = [(v, t, args.demos, s, settings, pretrained, args.work_dir, args.env_steps, args.evals,
                 args.eval_episodes, args.p, counts, slot) for slot, (v, t, s) in enumerate(starts)]
        for slot, (v, t, s) in enumerate(starts):  # runs a resumed driver reuses count as done from the start
            counts.set(slot, finished_env_steps(online_dir(start_dir(args.work_dir, v, t, args.demos, s), args.p),
                                                args.env_steps))
        for rows in runner.map(job, jobs):
            results += rows
    curves = pd.DataFrame([r for r in results if "speed" not in r]).sort_values(
        ["task", "variant", "seed", "env_steps"])
    speed = [r for r in results if "speed" in r]
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "curves.csv", curves.to_csv(index=False))
    command = "python scripts/transfer_online.py" + "".join(
        f" --{k} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in
        (("candidate", settings["candidate"]), ("tasks", args.tasks), ("demos", args.demos),
         ("env-steps", args.env_steps), ("evals", args.evals), ("eval-episodes", args.eval_episodes),
         ("seeds", args.seeds), ("variants", args.variants), ("p", args.p))) + (
        "" if args.transfer_tasks == args.tasks else f" --transfer-tasks {' '.join(args.transfer_tasks)}") + (
        "" if args.out.resolve() == DEFAULT_OUT.resolve() else f" --out {transfer._shown(args.out.resolve())}")
    meta = {"command": command, "pretrained": None if pretrained is None else transfer._shown(pretrained),
            "target": args.make_target, "target_p": TARGET_P, "target_tasks": list(transfer.HELD_OUT),
            "settings": settings, "tasks": args.tasks, "demos": args.demos, "env_steps": args.env_steps,
            "evals": args.evals, "eval_episodes": args.eval_episodes, "seeds": args.seeds, "p": args.p,
            "variants": args.variants, "transfer_tasks": args.transfer_tasks,
            "machine": machine(), "wall_time_s": round(time.perf_counter() - start, 1)}
    report(curves, speed, meta, args.out)
    print((args.out / "summary.md").read_text())


if __name__ == "__main__":
    main()
