"""Finetuning curves: recurrent SAC from pretrained MEMBOT-LSTM policies, per start, variant, task, p and seed.

    python scripts/finetune_curves.py [--env-steps N] [--starts sweep weak] [--sweep-variants sac sac_bc]
                                      [--weak-variants sac sac_bc bc_only] [--tasks ...] [--probs 0.5 1.0]
                                      [--weak-probs 0.5] [--weak-seeds 0 1 2]  (make finetune-curves)

Starts:
  sweep    the cpu eval-dropout sweep's MEMBOT-LSTM (full history, 5,000 pretraining steps): near the ceiling
  weak     the same policy config pretrained for only --weak-steps steps on the same demos (trained here if
           missing): a start with room to improve
Variants:
  sac      recurrent SAC (UTD 0.5) with a BC step on the standard demos every 2 updates, the anchor off
  sac_bc   the same with TD3+BC's anchor in the actor's loss (--actor-bc-weight x the demo action error, Q term
           divided by mean |Q|): `membot finetune`'s default
  bc_only  the same run with the actor never moved by SAC (actor_starts past the end): what the BC steps and
           the online data alone give, so the SAC gain can be read off

Each run is evaluated before finetuning (env step 0) and --evals times during it on the evaluation positions
(MT1 seed 1000, --eval-episodes episodes, deterministic actions, dropout p, ending at success). Jobs run in
--workers processes (or as Ray tasks: --backend ray [--ray-address auto]) and resume from their checkpoints under
--run-dir. Writes {curves.csv, curves.md, curves.png,
speed.json} to --out (results/finetune).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

from membot.data.writing import savefig_atomic, write_text_atomic
from membot.finetune import FinetuneConfig, finished_env_steps
from membot.parallel import BACKENDS, StepCounts, counted_bar, job_runner
from membot.paths import default_repo_id
from membot.protocols import PAPER_TASKS
from membot.results import RESULTS, machine, sweep_lstm_checkpoint

ROOT = Path(__file__).resolve().parent.parent

DEMOS = default_repo_id()
OUT = RESULTS / "finetune"
NEVER = 10**9  # actor_starts for bc_only
VARIANTS = ("sac", "sac_bc", "bc_only")
ANCHOR = FinetuneConfig.actor_bc_weight  # sac_bc's anchor weight: `membot finetune`'s default


def weak_start(run_dir: Path, steps: int) -> Path:
    """The sweep's MEMBOT-LSTM config (lr 3e-4, 64 windows) pretrained for ``steps`` steps only."""
    from lerobot_policy_membot import MembotConfig

    from membot.evaluation.methods import get_method
    from membot.training.pretrain import PretrainConfig, pretrain

    out = run_dir / f"weak_start_{steps}"
    policy = MembotConfig(**{**get_method("membot_lstm_full").policy_settings(), "optimizer_lr": 3e-4})
    return pretrain(PretrainConfig(repo_id=DEMOS, output_dir=str(out), policy=policy, steps=steps, batch_size=64,
                                   save_freq=steps, log_freq=max(1, steps // 10)), resume=True)


def curve_dir(run_dir: Path, start: str, variant: str, task: str, p: float, seed: int) -> Path:
    """Where one curve's run keeps its checkpoints and log."""
    return run_dir / f"{start}_{variant}" / (f"{task}_p{p:.2f}" + (f"_s{seed}" if seed else ""))


def job(args: tuple, counts: StepCounts | None = None, slot: int = 0) -> list[dict]:
    """Finetune one start (or resume it) and return its curve and speed; its env steps go to ``counts[slot]``."""
    import torch

    from membot.dropout import DropoutConfig
    from membot.finetune import FinetuneConfig, FinetuneEnv, PolicySource, finetune_curve

    start, ckpt, variant, task, p, seed, steps, run_dir, evals, eval_episodes, anchor = args
    torch.set_num_threads(1)
    out = curve_dir(run_dir, start, variant, task, p, seed)
    cfg = FinetuneConfig(policy=PolicySource(str(ckpt)), env=FinetuneEnv(task=task, dropout=DropoutConfig(p=p)),
                         output_dir=str(out), demo_repo_id=DEMOS, total_env_steps=steps,
                         learning_starts=min(500, steps // 4), actor_starts=NEVER if variant == "bc_only" else 500,
                         actor_bc_weight=anchor if variant == "sac_bc" else 0.0, utd=0.5, seed=seed,
                         eval_every=max(1, steps // evals), eval_episodes=eval_episodes,
                         save_every=max(1, steps // evals), resume=True, progress=False)
    curve, speed = finetune_curve(cfg, counts=counts, slot=slot)
    key = {"start": start, "variant": variant, "task": task, "p": p, "seed": seed}
    return [{**key, **r} for r in curve] + [{**key, "speed": True, **speed}]


def indexed_job(item: tuple[int, tuple, StepCounts | None]) -> tuple[int, list[dict]]:
    """``job`` with its place in the job list, so results finishing in any order are reported in list order; the
    place is also its slot in the runner's step counts."""
    index, args, counts = item
    return index, job(args, counts, index)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-steps", type=int, default=10_000)
    parser.add_argument("--starts", nargs="+", choices=["sweep", "weak"], default=["sweep", "weak"])
    parser.add_argument("--sweep-variants", nargs="+", choices=VARIANTS, default=["sac", "sac_bc"])
    parser.add_argument("--weak-variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    parser.add_argument("--actor-bc-weight", type=float, default=ANCHOR, help="the sac_bc variant's anchor weight")
    parser.add_argument("--tasks", nargs="+", default=list(PAPER_TASKS))
    parser.add_argument("--probs", nargs="+", type=float, default=[0.5, 1.0], help="p for the sweep start")
    parser.add_argument("--weak-probs", nargs="+", type=float, default=[0.5], help="p for the weak start")
    parser.add_argument("--weak-seeds", nargs="+", type=int, default=[0, 1, 2],
                        help="finetuning seeds for the weak start (the sweep start runs seed 0)")
    parser.add_argument("--weak-steps", type=int, default=300, help="pretraining steps of the weak start")
    parser.add_argument("--evals", type=int, default=5, help="evaluations during each run")
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="the sweep start (default: the cpu sweep's MEMBOT-LSTM)")
    parser.add_argument("--run-dir", type=Path, default=ROOT / "outputs" / "finetune_curves",
                        help="checkpoints and logs (runs resume from here)")
    parser.add_argument("--out", type=Path, default=OUT, help="where the tables and plot go")
    parser.add_argument("--report-only", action="store_true", help="rewrite the tables and plot from curves.csv")
    parser.add_argument("--workers", type=int, default=2, help="processes (or CPUs of a local Ray instance)")
    parser.add_argument("--backend", choices=BACKENDS, default="process", help="where the runs execute")
    parser.add_argument("--ray-address", default=None, help="a running Ray cluster (default: start a local one)")
    args = parser.parse_args()
    if args.report_only:
        saved = json.loads((args.out / "speed.json").read_text())
        report(saved["args"], pd.read_csv(args.out / "curves.csv"), saved["runs"], saved["machine"], args.out)
        return
    args.checkpoint = args.checkpoint or sweep_lstm_checkpoint()
    if not (args.checkpoint / "config.json").is_file():
        raise SystemExit(f"{args.checkpoint} missing: run `make eval-dropout PRESET=cpu` first (it trains it)")
    starts = {"sweep": args.checkpoint}
    if "weak" in args.starts:
        starts["weak"] = weak_start(args.run_dir, args.weak_steps)
    jobs = []
    for start in args.starts:
        variants, probs, seeds = ((args.weak_variants, args.weak_probs, args.weak_seeds) if start == "weak"
                                  else (args.sweep_variants, args.probs, [0]))
        jobs += [(start, starts[start], variant, t, p, seed, args.env_steps, args.run_dir, args.evals,
                  args.eval_episodes, args.actor_bc_weight)
                 for seed in seeds for variant in variants for t in args.tasks for p in probs]
    with job_runner(args.backend, args.workers, args.ray_address, slots=len(jobs)) as runner, \
            counted_bar(runner, args.env_steps * len(jobs), f"finetune {len(jobs)} runs", "step", True) as counts:
        for i, (start, _, variant, t, p, seed, *_) in enumerate(jobs):  # runs reused from --run-dir count as done
            counts.set(i, finished_env_steps(curve_dir(args.run_dir, start, variant, t, p, seed), args.env_steps))
        finished = dict(runner.map(indexed_job, [(i, j, counts) for i, j in enumerate(jobs)]))
    results = [r for i in range(len(jobs)) for r in finished[i]]
    curves = pd.DataFrame([r for r in results if "speed" not in r])
    speed = [r for r in results if "speed" in r]
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "curves.csv", curves.to_csv(index=False))
    m = machine()
    saved_args = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()
                  if k not in ("run_dir", "out", "report_only", "workers", "backend", "ray_address")}
    ckpt = args.checkpoint.resolve()
    saved_args["checkpoint"] = str(ckpt.relative_to(ROOT) if ckpt.is_relative_to(ROOT) else ckpt)
    write_text_atomic(args.out / "speed.json",
                      json.dumps({"runs": speed, "machine": m, "args": saved_args}, indent=1) + "\n")
    report(saved_args, curves, speed, m, args.out)


LABELS = {"sac": "SAC", "sac_bc": "SAC + BC anchor", "bc_only": "BC only"}
COLORS = {"sac": "tab:purple", "sac_bc": "tab:green", "bc_only": "tab:pink"}
P_STYLES = {0.5: "-", 1.0: "--"}


def _pct(values) -> str:
    return "/".join(f"{100 * v:.0f}" for v in values)


def _points(values: list[float]) -> str:
    """Mean change in points, each seed's in brackets when there are several."""
    mean = f"{sum(values) / len(values):+.1f}"
    return mean + (f" [{', '.join(f'{v:+.0f}' for v in values)}]" if len(values) > 1 else "")


def report(a: dict, curves: pd.DataFrame, speed: list[dict], m: dict, out: Path) -> None:
    """Tables and plot; with several seeds a cell is the mean over seeds, per-seed values in brackets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "seed" not in curves:  # curves.csv written before seeds existed
        curves = curves.assign(seed=0)
    run = ["start", "variant", "task", "p"]
    tasks = list(dict.fromkeys(curves.task))
    starts = list(dict.fromkeys(curves.start))
    fig, axes = plt.subplots(len(starts), len(tasks), figsize=(4.4 * len(tasks), 3.4 * len(starts)), squeeze=False)
    for row, start in zip(axes, starts, strict=True):
        for ax, task in zip(row, tasks, strict=True):
            here = curves[(curves.start == start) & (curves.task == task)]
            for (variant, p), c in here.groupby(["variant", "p"], sort=False):
                by_step = c.groupby("env_steps").success
                mean, n = 100 * by_step.mean(), int(by_step.size().max())
                ax.plot(mean.index, mean.values, marker="o", color=COLORS[variant], linestyle=P_STYLES.get(p, ":"),
                        label=f"{LABELS[variant]}, p={p:.1f}" + (f" ({n} seeds)" if n > 1 else ""))
                if n > 1:
                    ax.fill_between(mean.index, 100 * by_step.min(), 100 * by_step.max(), color=COLORS[variant],
                                    alpha=0.12)
            ax.set_title(f"{task}, {start} start")
            ax.set_xlabel("finetuning env steps (0 = pretrained only)")
            several = here.groupby(run + ["env_steps"]).size().max() > 1
            ax.set_ylabel("eval success (%" + ("; band: min-max over seeds)" if several else ")"))
            ax.set_ylim(-5, 105)
            ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    savefig_atomic(fig, out / "curves.png", dpi=110)
    n_evals = int(curves.groupby(run + ["seed"]).size().max()) - 1
    command = " ".join(f"--{k.replace('_', '-')} " + (" ".join(map(str, v)) if isinstance(v, list) else str(v))
                       for k, v in a.items() if k != "checkpoint")
    seeds = a.get("weak_seeds", [0])
    anchored = ("SAC + BC anchor (sac_bc): the same with TD3+BC's anchor in the actor's loss, (alpha log pi - Q) / "
                f"mean|Q| + {a.get('actor_bc_weight', ANCHOR)} x the squared error of the deterministic action on a "
                "demo batch (`membot finetune`'s default). " if "sac_bc" in set(curves.variant) else "")
    start_text = {  # only the starts this report holds
        "sweep": f"Sweep start: `{a['checkpoint']}`, the cpu eval-dropout sweep's MEMBOT-LSTM (full history, "
                 "5,000 pretraining steps), finetuning seed 0.",
        "weak": f"Weak start: the cpu eval-dropout sweep's MEMBOT-LSTM config pretrained for {a['weak_steps']} "
                "steps on its demos (local/metaworld_standard, 60 episodes per task), finetuning seeds "
                f"{', '.join(map(str, seeds))}."}
    lines = ["# Finetuning curves (`scripts/finetune_curves.py`)", "",
             f"Command: `python scripts/finetune_curves.py {command}`.", "",
             f"Machine: {m['cpu']}, {m['cores']} cores, 2 runs at a time, 1 thread each.",
             "",
             "- " + " ".join(start_text[s_] for s_ in dict.fromkeys(curves.start))
             + " (The seed drives the training positions' order, dropout masks, sampling and exploration; the start "
             "and the evaluation are the same for every seed.)",
             "- SAC: `membot finetune` at UTD 0.5 with its anchor off (actor_bc_weight 0): batches of 8 whole "
             "episodes, 8-step TD targets, rewards x 0.01, 2 critics, actor lr 1e-5, critic lr 1e-4, 500 "
             "critic-only updates first, a BC step "
             "(lambda 0.1) every 2 updates. " + anchored + "BC only: the same run with the actor never moved by SAC. "
             "Training episodes run to the 150-step horizon at the run's p.",
             f"- Eval: {a['eval_episodes']} episodes on the MT1(seed=1000) positions, deterministic actions, "
             "dropout p, ending at success (the eval-dropout harness). The paper finetuned for 100,000 env steps; "
             f"this machine's budget is {a['env_steps']:,} per run.", "",
             "Success (%) / mean return at each evaluation (at the env step given: evaluations wait for the "
             "episode end). With several seeds: the mean over seeds, each seed's success in brackets.", "",
             "| start | variant | task | p | seeds | pretrained | "
             + " | ".join(f"eval {i + 1}" for i in range(n_evals)) + " |",
             "|---|---|---|---|---|---|" + "---|" * n_evals]
    change = ["", "Change in success (points), last evaluation minus pretrained, and mean over the evaluations after "
              "step 0 minus pretrained (mean over seeds, each seed in brackets):", "",
              "| start | variant | task | p | last - pretrained | mean - pretrained |", "|---|---|---|---|---|---|"]
    gains = {}  # (start, variant, task, p) -> {seed: (last, mean over evaluations) gain in success points}
    for key, c in curves.groupby(run, sort=False):
        cells = []
        for step, e in c.groupby("env_steps"):
            cell = f"{100 * e.success.mean():.0f}% / {e['return'].mean():.0f}"
            if len(e) > 1:
                cell += f" [{_pct(e.sort_values('seed').success)}]"
            cells.append(cell + ("" if step == 0 else f" (@{step})"))
        lines.append("| " + " | ".join(map(str, key[:3])) + f" | {key[3]:.2f} | {c.seed.nunique()} | "
                     + " | ".join(cells) + " |")
        per_seed = {}
        for seed, r in c.groupby("seed"):
            r = 100 * r.sort_values("env_steps").success
            per_seed[seed] = (r.iloc[-1] - r.iloc[0], r.iloc[1:].mean() - r.iloc[0])
        gains[key] = per_seed
        change.append("| " + " | ".join(map(str, key[:3])) + f" | {key[3]:.2f} | "
                      + " | ".join(_points([g[i] for g in per_seed.values()]) for i in (0, 1)) + " |")
    lines += change
    for start, variant in sorted({k[:2] for k in gains if k[1] != "bc_only"}):
        both = [(task, p) for s_, v, task, p in gains if (s_, v) == (start, variant) and
                (start, "bc_only", task, p) in gains]
        if not both:
            continue
        lines += ["", f"{LABELS[variant]} minus BC only ({start} start, the same seeds paired), success points at "
                  "the last evaluation / mean over evaluations; mean over seeds, each seed in brackets:", ""]
        for task, p in both:
            sac, bc = gains[start, variant, task, p], gains[start, "bc_only", task, p]
            diffs = [(sac[s][0] - bc[s][0], sac[s][1] - bc[s][1]) for s in sorted(sac.keys() & bc.keys())]
            lines.append(f"- {task} p={p:.2f}: " + " / ".join(_points([d[i] for d in diffs]) for i in (0, 1)))
    lines += ["", "Wall time of each run's finetuning (over resumes; not the start's evaluation). A run that shared "
              "the 2 cores with other jobs than its pool partner is slower.", "",
              "| start | variant | task | p | seed | env steps | seconds | env steps/s (incl. updates) |",
              "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['start']} | {r['variant']} | {r['task']} | {r['p']:.2f} | {r.get('seed', 0)} | "
              f"{r['env_steps']} | {r['seconds']:.0f} | {r['env_steps'] / r['seconds']:.1f} |" for r in speed]
    write_text_atomic(out / "curves.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
