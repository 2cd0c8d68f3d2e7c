"""Offline transfer to held-out tasks: a pretrained MEMBOT belief with a new head trained on N demos of a task it
never saw, against the same architecture and a memoryless policy trained from scratch on the same demos
(make results-transfer).

    python scripts/transfer.py [--belief tuned5|tcp5|wide15|wide36|robomimic3|metaworld5|both8] [--tasks TASK ...]
                               [--demos 1 3 10 30] [--steps 1000] [--seeds 0 1 2] [--episodes 20]
                               [--belief-seeds 1001 1002] [--steps-grid 125 250 500 1000] [--out results/transfer]

Pretrained belief (--belief):
  tuned5  `make results-tuned`'s MEMBOT-LSTM (Partial-10) at its validation-chosen settings (or --candidate's; the
          make targets pin the one their committed results used), trained on the five MetaWorld tasks of the
          standard protocol (make results-transfer)
  tcp5    `make results-tuned-tcp`'s MEMBOT-LSTM (Partial-10) at the settings its validation split chose, trained on
          the same five tasks with the reach demos steering the TCP onto the goal (--expert_aim=tcp). Its
          from-scratch rows use the same settings, so they are trained here too, in their own work folder
          (make results-transfer-tcp5)
  wide15  the same recipe (method, candidate settings, steps, seed) on fifteen tasks: the five and ten more, among
          them a sibling of each held-out task (button-press, coffee-push, window-close, faucet-close); collected
          and trained here when missing (make results-transfer-wide15)
  wide36  the same recipe on every MetaWorld task (MT50) but the fourteen held out (the four and the wider ten):
          thirty-six tasks, the five among them; collected and trained here when missing
          (make results-transfer-wide36)
  robomimic3  cross-source: the same recipe on robosuite only, Lift, PickPlaceCan and NutAssemblySquare (`make
          results-robomimic`'s 188-200 scripted demos each), one source each, through `membot combine`; the
          MetaWorld tasks arrive as a new source (a new input adapter, with MetaWorld's own state statistics)
          (make results-transfer-robomimic3)
  metaworld5  cross-source the other way: the same recipe on the five MetaWorld tasks as a one-source combined
          dataset (so that it can take a new source), adapted to robosuite Lift, held out, from `make
          results-robomimic`'s Lift demos (make results-transfer-metaworld5)
  both8   multi-source: the same recipe on the five MetaWorld tasks and the three robosuite ones in one run (four
          sources); the MetaWorld held-out tasks join its MetaWorld source, input maps and all, so it answers
          whether robosuite data beside MetaWorld helps MetaWorld transfer (make results-transfer-both8)

Held-out demos: `make results-new-tasks`' dataset (60 scripted demos of each of four MT1 tasks outside the five), the
wider ten's (the same for the ten tasks the wide15 belief adds, held out from the five-task beliefs: make
results-transfer-wider10), or a robosuite task's converted dataset; each is collected when missing. A run takes the
task's first N episodes (nested: N = 1 is in N = 3). A task the belief was pretrained on is refused.
Variants, each trained for --steps steps at batch 64 and lr 3e-4 with the pretrained run's settings:

  transfer           --policy.path=PRETRAINED --policy.new_tasks=[task] --policy.freeze_belief=true (the new
                     task's input map fitted on its N demos: --policy.input_map_range's default)
  transfer_finetune  the same without freezing: every part starts from the pretrained weights and trains
  transfer_unmapped  transfer with --policy.input_map_range=0: no input map (the first measurement); same-source
                     beliefs only (a new source's adapter is trained, so its tasks have no map)
  scratch            the same architecture and settings, from random initialisation
  memoryless         the memoryless MLP (memoryless_encoder's config, the same settings), from scratch
  transfer_b<seed>   transfer from the same recipe pretrained with training seed <seed> (--belief-seeds; tuned
                     and wide beliefs): how much the ratio owes to one pretraining run

Each is evaluated on the test split (positions MT1(task, seed 1000 + s), or robosuite placements seeded from the same
number; masks by (seed, episode)), iid at p = 0.5 and 1.0. Nothing here is chosen on these cells: the settings are
the pretrained run's, and the steps --steps, or, with --steps-grid, each run's own checkpoint at the grid's step
count with the best success on the validation split (positions MT1(task, seed 2000 + s), masks of their own) at
p = 0.5 and 1.0 pooled, the same grid for every variant (make results-transfer-steps). The scratch rows normalise
with the held-out dataset's statistics (all its demos), the transfer rows with the pretrained checkpoint's (then the
input map), or, from a new source, with the held-out dataset's too.
Every run resumes from its checkpoint and every cell from the sweep's cell log under --work-dir, one folder per
tuning candidate; a run folder trained with other settings is refused rather than reused.
Writes {runs.csv, summary.md, summary.json, fig_transfer.png} to --out; with a steps grid also validation.csv
(every grid point's validation episodes) and runs_last_step.csv (the test episodes at the grid's largest count).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from membot.data.writing import holds_dataset, savefig_atomic, write_text_atomic
from membot.results import RESULTS, machine

ROOT = Path(__file__).resolve().parent.parent
# the four tasks of make results-new-tasks: two presses (like handle-press), a slide (like drawer-close and
# plate-slide) and a rotation none of the five has
HELD_OUT = ("button-press-topdown-v3", "coffee-button-v3", "window-open-v3", "faucet-open-v3")
DATASET = "local/metaworld_standard_new4"  # make results-new-tasks
# ten more MT1 tasks whose scripted experts succeed within the standard protocol's 150 steps (6 of 6 tried on each)
WIDER = ("door-close-v3", "drawer-open-v3", "window-close-v3", "button-press-v3", "coffee-push-v3", "faucet-close-v3",
         "lever-pull-v3", "reach-wall-v3", "dial-turn-v3", "sweep-into-v3")
# the same ten as held-out tasks of the five-task beliefs, which never saw them (make results-transfer-wider10): a
# dataset of their own, so that the from-scratch rows normalise with held-out demos only, as on the four
WIDER_DATASET = "local/metaworld_standard_wider10"
TRANSFERS = ("transfer", "transfer_finetune", "transfer_unmapped")  # from the pretrained checkpoint
VARIANTS = (*TRANSFERS, "scratch", "memoryless")
ROBOMIMIC = ("Lift", "PickPlaceCan", "NutAssemblySquare")
ROBOMIMIC_DATA = ROOT / "outputs" / "robomimic" / "data"  # make results-robomimic
MW_PRETRAINING = "local/metaworld_standard"  # the five tasks' demos, make results-tuned's pretraining data
# beliefs a tuning run trained: its results folder (whose selection names the candidate) and its demos' reach aim
TUNED_BELIEFS = {"tuned5": ("tuned", "hand"), "tcp5": ("tuned_tcp", "tcp")}


@dataclass(frozen=True)
class CrossSource:
    """A belief pretrained on a `membot combine` dataset whose held-out tasks join as ``new_source``: a source it
    never saw (another simulator), or one of its own."""

    sources: tuple[str, ...]  # pretraining sources: robomimic task names (one source each), or "metaworld"
    label: str  # the pretraining simulators, as the tables name them
    new_source: str  # the source name the held-out tasks get
    held_out: tuple[str, ...]

    @property
    def new(self) -> bool:
        return self.new_source not in self.sources


@dataclass(frozen=True)
class WideBelief:
    """A belief pretrained on the five tasks and more MetaWorld tasks: a named list, or every other MT50 task."""

    dataset: str  # the repo id its demos are written under
    added: tuple[str, ...] = ()  # the tasks it adds to the five
    rest_of_mt50: bool = False  # adds every MT50 task but the five and the fourteen held out, instead of a list


WIDE_BELIEFS = {"wide15": WideBelief("local/metaworld_standard_wide15", added=WIDER),
                "wide36": WideBelief("local/metaworld_standard_wide36", rest_of_mt50=True)}

CROSS_SOURCE = {"robomimic3": CrossSource(ROBOMIMIC, "robosuite", "metaworld", HELD_OUT),
                "metaworld5": CrossSource(("metaworld",), "MetaWorld", "robosuite", ("Lift",)),
                "both8": CrossSource(("metaworld", *ROBOMIMIC), "MetaWorld + robosuite", "metaworld", HELD_OUT)}


def wide_tasks(belief: str) -> tuple[str, ...]:
    """The tasks a wide belief adds to the five: wide15's ten, or (wide36) every other MT50 task but the fourteen
    held out, in MetaWorld's order."""
    from metaworld.env_dict import MT50_V3

    from membot.protocols import METAWORLD_TASKS

    wide = WIDE_BELIEFS[belief]
    if not wide.rest_of_mt50:
        return wide.added
    excluded = {*METAWORLD_TASKS, *HELD_OUT, *WIDER}
    return tuple(t for t in MT50_V3 if t not in excluded)


def held_out_data(task: str) -> tuple[str, Path]:
    """(repo id, root) of a held-out task's demos: the new-tasks MetaWorld dataset, or a converted robomimic one."""
    from membot.data.writing import default_root

    if task in ROBOMIMIC:
        return f"local/{task}", ROBOMIMIC_DATA / task
    repo_id = WIDER_DATASET if task in WIDER else DATASET
    return repo_id, default_root(repo_id)


def check_held_out(tasks, pretraining_tasks) -> None:
    """A held-out task must be one the belief never saw: the ten wider tasks are the wide15 belief's own."""
    seen = sorted(set(tasks) & set(pretraining_tasks))
    if seen:
        raise SystemExit(f"--tasks {seen}: the belief was pretrained on these, so they are not held out; choose "
                         f"tasks outside its pretraining set {sorted(pretraining_tasks)}")


def variants_of(belief: str) -> tuple[str, ...]:
    """A new source's tasks get no input map (its adapter is trained), so they have no unmapped variant."""
    new = belief in CROSS_SOURCE and CROSS_SOURCE[belief].new
    return tuple(v for v in VARIANTS if not (new and v == "transfer_unmapped"))


def is_transfer(variant: str) -> bool:
    """A variant that starts from a pretrained belief: one of TRANSFERS, or transfer_b<seed> (--belief-seeds)."""
    return variant in TRANSFERS or variant.startswith("transfer_b")


def transfers_of(variants) -> tuple[str, ...]:
    return tuple(v for v in variants if is_transfer(v))


def method_of(variant: str) -> str:
    return "membot_lstm_partial10" if is_transfer(variant) else METHOD_OF[variant]


METHOD_OF = {"scratch": "membot_lstm_partial10", "memoryless": "memoryless_encoder"}
PROBS = (0.5, 1.0)


def candidate_of(belief: str, candidate: str | None = None) -> str:
    """The tuning candidate a run uses: ``candidate``, else the one make results-tuned chose for the belief's
    tuning run on its validation split (the cross-source and wide beliefs take tuned5's)."""
    from membot.evaluation.tuning import CANDIDATES

    folder, _ = TUNED_BELIEFS.get(belief, TUNED_BELIEFS["tuned5"])
    name = candidate or json.loads((RESULTS / "eval_dropout" / folder / "selection.json").read_text()
                                   )["chosen"]["membot_lstm_partial10"]
    if name not in CANDIDATES:
        raise SystemExit(f"--candidate {name} is not a tuning candidate; choose one of {sorted(CANDIDATES)}")
    return name


def _recipe(belief: str, candidate: str | None, train_seed: int | None = None) -> tuple[Any, dict]:
    """The tuning run's validation sweep that pretrains the belief's recipe, and what the runs record of it: the
    candidate's settings, the pretraining tasks and the reach experts' aim."""
    from membot.evaluation.tuning import CANDIDATES, TuneDropoutConfig

    _, aim = TUNED_BELIEFS.get(belief, TUNED_BELIEFS["tuned5"])
    name = candidate_of(belief, candidate)
    tuning = TuneDropoutConfig(expert_aim=aim)
    recipe = tuning.validation_sweep(name, train_seed if train_seed is not None else tuning.train_seeds[0])
    return recipe, {"candidate": name, **vars(CANDIDATES[name]), "pretraining_tasks": list(recipe.tasks),
                    "expert_aim": aim}


def tuned_settings(belief: str, candidate: str | None = None) -> dict:
    """What ``pretrained_checkpoint`` returns beside a tuned belief's checkpoint, without training it: the runs that
    start from scratch need only these settings."""
    if belief not in TUNED_BELIEFS:
        raise SystemExit(f"belief {belief!r} is not a tuned belief {sorted(TUNED_BELIEFS)}")
    return _recipe(belief, candidate)[1]


def pretrained_checkpoint(belief: str, work: Path, candidate: str | None = None,
                          train_seed: int | None = None) -> tuple[Path, dict]:
    """The belief's MEMBOT-LSTM (Partial-10) checkpoint, its pretraining tasks and its candidate settings: the ones
    make results-tuned chose for it on the validation split, or ``candidate``. A missing checkpoint is trained (and
    its dataset collected) here; ``train_seed`` (tuned and wide beliefs) pretrains the same recipe with another seed, as
    the tuning's test stage does."""
    import dataclasses

    from membot.data.writing import MEMBOT_META
    from membot.evaluation.sweep import ensure_dataset
    from membot.evaluation.sweep_training import checkpoint_dir, ensure_checkpoints

    recipe, tuned = _recipe(belief, candidate, train_seed)
    settings = {k: v for k, v in tuned.items() if k not in ("pretraining_tasks", "expert_aim")}
    if train_seed is not None and belief in CROSS_SOURCE:
        raise SystemExit(f"--belief-seeds applies to the tuned and wide beliefs "
                         f"{sorted([*TUNED_BELIEFS, *WIDE_BELIEFS])}, not {belief}")
    if belief in TUNED_BELIEFS:
        # the tuning run's own validation checkpoint; trained here (its demos collected) when that run has not been
        # made: the training seed does not depend on the other methods, so the weights are the ones it would train
        run = dataclasses.replace(recipe, methods=["membot_lstm_partial10"])
        ensure_dataset(run)
        ensure_checkpoints(run)
        return checkpoint_dir(run, "membot_lstm_partial10"), tuned
    if belief in CROSS_SOURCE:
        cross = CROSS_SOURCE[belief]
        path = cross_source_checkpoint(belief, recipe, settings, work)
        tasks = sorted(json.loads((path / "config.json").read_text())["task_names"])
        return path, {**settings, "pretraining_tasks": tasks, "pretraining_source": cross.label}
    wide = dataclasses.replace(recipe, tasks=[*recipe.tasks, *wide_tasks(belief)],
                               dataset_repo_id=WIDE_BELIEFS[belief].dataset,
                               dataset_root=None, methods=["membot_lstm_partial10"],
                               work_dir=str(work / f"pretrain_{belief}"),
                               output_dir=str(work / f"pretrain_{belief}" / "unused"))
    root = ensure_dataset(wide)
    ensure_checkpoints(wide)
    # how well each pretraining task's scripted expert did: every demo is kept, successful or not
    experts = json.loads((root / MEMBOT_META).read_text())["expert_success_rate"]
    return checkpoint_dir(wide, "membot_lstm_partial10"), {**settings, "pretraining_tasks": list(wide.tasks),
                                                           "pretraining_expert_success": experts}


def cross_source_checkpoint(belief: str, recipe, settings: dict, work: Path) -> Path:
    """A cross-source belief: its sources combined into one multi-source dataset, then pretrained with the tuned
    recipe (method, candidate settings, steps, batch, seed); both made here when missing, and resumed."""
    from lerobot_policy_membot import MembotConfig
    from lerobot_policy_membot.sources import SOURCES_META

    from membot.data.combine import CombineConfig, combine
    from membot.data.writing import default_root
    from membot.evaluation.methods import get_method
    from membot.evaluation.sweep import ensure_dataset
    from membot.training.pretrain import PretrainConfig, pretrain

    repo_id = f"local/membot_{belief}_combined"
    if not (default_root(repo_id) / SOURCES_META).is_file():
        if "metaworld" in CROSS_SOURCE[belief].sources:
            ensure_dataset(recipe)  # the five tasks' demos, collected as make results-tuned does when missing
        where = {t: (default_root(MW_PRETRAINING) if t == "metaworld" else ROBOMIMIC_DATA / t)
                 for t in CROSS_SOURCE[belief].sources}
        missing = [str(w) for w in where.values() if not holds_dataset(w)]
        if missing:
            raise SystemExit(f"pretraining datasets {missing} are missing: run `make results-robomimic` first")
        combine(CombineConfig(sources={t: str(w) for t, w in where.items()}, repo_id=repo_id))
    policy = MembotConfig(**{**get_method("membot_lstm_partial10").policy_settings(settings["policy"]),
                             "optimizer_lr": settings["lr"], "device": "cpu"})
    steps = settings["train_steps"]
    return pretrain(PretrainConfig(repo_id=repo_id, output_dir=str(work / f"pretrain_{belief}"), policy=policy,
                                   steps=steps, batch_size=recipe.batch_size, seed=1000, save_freq=max(1, steps // 4),
                                   log_freq=max(1, steps // 20)), resume=True)


def ensure_held_out_data(tasks) -> None:
    """Collect the MetaWorld held-out demos when missing, as make results-new-tasks does (its cpu preset: 60 scripted
    demos of each task), the four's and the wider ten's datasets, so that the transfer targets run from a fresh
    clone."""
    from membot.evaluation.sweep import EvalDropoutConfig, ensure_dataset

    for group, repo_id in ((HELD_OUT, DATASET), (WIDER, WIDER_DATASET)):
        if any(t in group for t in tasks):
            ensure_dataset(EvalDropoutConfig(preset="cpu", tasks=list(group), dataset_repo_id=repo_id,
                                             progress=False))


def task_episodes(task: str) -> list[int]:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    repo_id, root = held_out_data(task)
    if not holds_dataset(root):
        raise SystemExit(f"{root} is missing: run `make results-new-tasks` or `make results-transfer-wider10` "
                         "(MetaWorld), or `make results-robomimic` (robosuite) first")
    episodes = LeRobotDatasetMetadata(repo_id, root=root).episodes
    found = [int(e) for e, tasks in zip(episodes["episode_index"], episodes["tasks"], strict=True) if task in tasks]
    if not found:
        raise SystemExit(f"dataset {repo_id} at {root} has no demos of {task}: held-out MetaWorld tasks are the "
                         f"four {list(HELD_OUT)} and the ten {list(WIDER)}")
    return found


def train(variant: str, task: str, episodes: list[int], seed: int, steps: int, settings: dict, pretrained: Path,
          out: Path, new_source: str | None = None, save_freq: int | None = None) -> Path:
    """One adaptation or from-scratch run through `membot train` (resumes from its newest checkpoint), saved every
    ``save_freq`` steps (default: at the end only)."""
    from lerobot_policy_membot import MembotConfig

    from membot.evaluation.methods import get_method
    from membot.training.pretrain import PretrainConfig, pretrain
    from membot.training.train import last_model, last_step
    from membot.training.train import main as membot_train

    save_freq = save_freq or steps
    repo_id, root = held_out_data(task)
    if last_step(out) == 0 and out.exists():
        shutil.rmtree(out)  # this script's own run folder, stopped before its first checkpoint
    own = (settings["policy"] if variant.startswith("transfer")
           else get_method(method_of(variant)).policy_settings(settings["policy"]))
    expected = {**own, "optimizer_lr": settings["lr"]}
    if last_step(out) > 0:
        check_run_settings(out, expected)
    if variant.startswith("transfer"):
        if last_step(out) >= steps:
            return last_model(out)
        if last_step(out) > 0:
            return membot_train([f"--config_path={last_model(out) / 'train_config.json'}", "--resume=true"],
                                progress=False)
        return membot_train([f"--policy.path={pretrained}", f"--dataset.repo_id={repo_id}", f"--dataset.root={root}",
                             f"--dataset.episodes={episodes}", f"--policy.new_tasks={json.dumps([task])}",
                             *([f"--policy.new_task_source={new_source}"] if new_source else []),
                             f"--policy.freeze_belief={str(variant != 'transfer_finetune').lower()}",
                             *(["--policy.input_map_range=0"] if variant == "transfer_unmapped" else []),
                             "--policy.push_to_hub=false",
                             f"--policy.optimizer_lr={settings['lr']}", f"--steps={steps}", "--batch_size=64",
                             f"--seed={seed}", f"--save_freq={save_freq}", f"--log_freq={max(1, steps // 10)}",
                             "--num_workers=0", f"--output_dir={out}"], progress=False)
    policy = MembotConfig(**expected, device="cpu")
    return pretrain(PretrainConfig(repo_id=repo_id, root=str(root), episodes=episodes, output_dir=str(out),
                                   policy=policy, steps=steps, batch_size=64, seed=seed, save_freq=save_freq,
                                   log_freq=max(1, steps // 10), progress=False), resume=True)


def check_run_settings(out: Path, expected: dict) -> None:
    """Refuse to resume or reuse a run trained with other settings (another tuning candidate in the same work
    folder), which would otherwise pass for this candidate's run."""
    from membot.training.train import last_model

    config = last_model(out) / "config.json"
    trained = json.loads(config.read_text())
    differ = {k: (trained.get(k), v) for k, v in expected.items() if trained.get(k) != v}
    if differ:
        raise SystemExit(f"{config} was trained with other settings than this run's ("
                         + ", ".join(f"{k}: {a!r} there, {b!r} here" for k, (a, b) in differ.items())
                         + "): use another --work-dir")


def evaluate(variant: str, task: str, seed: int, ckpt: Path, probs, episodes: int, split: str, out: Path
             ) -> pd.DataFrame:
    """One checkpoint's episodes on a split (test: positions MT1(task, seed 1000 + s); validation: 2000 + s), iid."""
    from membot.evaluation.sweep import EvalDropoutConfig, run_eval_dropout

    method = method_of(variant)
    robomimic = {task: str(held_out_data(task)[1])} if task in ROBOMIMIC else {}
    cfg = EvalDropoutConfig(preset="cpu", split=split, tasks=[task], methods=[method],
                            checkpoints={method: str(ckpt)}, robomimic=robomimic, modes=["iid"], obs_probs=list(probs),
                            seeds=[seed], episodes=episodes, workers=1, output_dir=str(out / "eval"),
                            work_dir=str(out / "eval_work"), progress=False)
    return pd.read_csv(run_eval_dropout(cfg) / "episodes.csv")


def choose_steps(validation: dict[int, float]) -> int:
    """The step count whose checkpoint has the highest validation success; ties go to the fewest steps."""
    return max(sorted(validation), key=lambda k: validation[k])


def job(args: tuple) -> tuple[list[dict], list[dict], list[dict]]:
    """Train one (task, N, variant, seed) and evaluate it at p = 0.5 and 1.0 on the test split; with a steps grid,
    the checkpoint tested is the grid's step count with the best validation success (both p pooled, val_episodes
    a p), and the grid's largest is tested too, for what the choice bought. Returns per-episode rows: (test,
    validation, test at the largest step count; empty without a grid)."""
    import torch
    from lerobot.common.train_utils import get_step_checkpoint_dir

    variant, task, n, seed, steps, settings, pretrained, work, episodes, belief, grid, val_episodes = args
    torch.set_num_threads(1)
    # the from-scratch rows do not depend on the belief: every belief's table shares them
    prefix = f"{belief}_" if belief != "tuned5" and is_transfer(variant) else ""
    run = work / task / f"n{n}" / f"{prefix}{variant}_s{seed}"
    cross = CROSS_SOURCE.get(belief)
    grid = sorted(grid or [steps])
    ckpt = train(variant, task, task_episodes(task)[:n], seed, grid[-1], settings, pretrained, run / "train",
                 new_source=cross.new_source if cross else None, save_freq=math.gcd(*grid))
    key = {"variant": variant, "task": task, "demos": n, "seed": seed}

    def rows(k: int, records: pd.DataFrame) -> list[dict]:
        return [{**key, "steps": k, "p": r.p, "episode": r.episode, "success": bool(r.success)}
                for r in records.itertuples()]

    if len(grid) == 1:
        return rows(grid[0], evaluate(variant, task, seed, ckpt, PROBS, episodes, "test", run)), [], []
    at = {k: get_step_checkpoint_dir(run / "train", grid[-1], k) / "pretrained_model" for k in grid}
    missing = [str(path) for path in at.values() if not path.is_dir()]
    if missing:
        raise SystemExit(f"{run / 'train'} has no checkpoint at {missing}: it was trained without this steps grid; "
                         "use another --work-dir")
    val = {k: evaluate(variant, task, seed, at[k], PROBS, val_episodes, "validation", run / f"val_{k}") for k in grid}
    chosen = choose_steps({k: float(v.success.mean()) for k, v in val.items()})
    test = {k: rows(k, evaluate(variant, task, seed, at[k], PROBS, episodes, "test", run / f"test_{k}"))
            for k in {chosen, grid[-1]}}
    return test[chosen], [r for k, v in val.items() for r in rows(k, v)], test[grid[-1]]


def first_at_bar(rate: pd.Series, bar: float) -> int | None:
    """The first point of a curve (success indexed by demos or env steps, ascending) that reaches the bar, above 0;
    None where none does."""
    return next((int(n) for n, s in rate.items() if s >= bar and s > 0), None)


def efficiency(cells: pd.DataFrame, task: str, p: float, variants=VARIANTS) -> dict:
    """Demos each variant needs to reach 90% of the from-scratch plateau (its best over the N grid), and the
    ratio scratch / transfer per transfer variant; None where a variant never reaches it on the grid."""
    rows = cells[(cells.task == task) & (cells.p == p)]
    rate = {v: rows[rows.variant == v].set_index("demos")["success"].sort_index() for v in variants}
    bar = 0.9 * rate["scratch"].max()
    need = {v: first_at_bar(r, bar) for v, r in rate.items()}
    ratios = {v: need["scratch"] / need[v] if need["scratch"] and need[v] else None for v in transfers_of(variants)}
    return {"task": task, "p": p, "scratch_plateau": float(rate["scratch"].max()), "bar": bar, "demos_needed": need,
            "ratio_scratch_over_transfer": ratios.get("transfer"), "ratios": ratios}


def pooled_cells(records: pd.DataFrame) -> pd.DataFrame:
    """The sweep's pooled Wilson intervals, with the variant as its method and N as its mode."""
    from membot.evaluation.report import success_intervals

    return (success_intervals(records.rename(columns={"variant": "method", "demos": "mode"}))
            .rename(columns={"method": "variant", "mode": "demos", "success_low": "low", "success_high": "high"}))


def efficiency_lines(eff: list[dict], transfers) -> list[str]:
    """The demos-needed table of ``efficiency`` records, one row per (task, p)."""
    lines = ["| task | p | scratch plateau | scratch needs | " + " | ".join(f"{v} needs (ratio)" for v in transfers)
             + " |", "|---|---|---|---|" + "---|" * len(transfers)]
    for e in eff:
        need = e["demos_needed"]
        lines.append(f"| {e['task']} | {e['p']:.1f} | {e['scratch_plateau']:.0f}% | {need['scratch'] or 'not reached'}"
                     " | " + " | ".join(f"{need[v]} ({e['ratios'][v]:.2g}x)" if e["ratios"][v] else
                                        f"{need[v] or 'not reached'} (n/a)" for v in transfers) + " |")
    return lines


def make_target(out: Path, meta: dict) -> str:
    """The make target that writes ``out``: results/transfer_<name> is make results-transfer-<name>'s folder; a
    folder elsewhere is named by the run it holds."""
    if out.resolve().parent == RESULTS.resolve():
        return "make results-" + out.name.replace("_", "-")
    belief = meta.get("belief", "tuned5")
    suffix = ("-steps" if meta.get("steps_grid") else "-belief-seeds" if meta.get("belief_seeds") else
              "" if belief == "tuned5" else f"-{belief}")
    return "make results-transfer" + suffix


def report(records: pd.DataFrame, meta: dict, out: Path) -> None:
    """summary.md, summary.json and fig_transfer.png in ``out``; with a steps grid, also the same runs' ratios at
    the grid's largest step count, from ``out``/runs_last_step.csv."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = pooled_cells(records)
    variants = tuple(meta["variants"])
    transfers = transfers_of(variants)
    eff = [efficiency(cells, t, p, variants) for t in meta["tasks"] for p in PROBS]
    source = meta["settings"].get("pretraining_source", "MetaWorld")
    grid = meta.get("steps_grid")
    extra = {}
    if grid:
        last = pooled_cells(pd.read_csv(out / "runs_last_step.csv"))
        val = pd.read_csv(out / "validation.csv").groupby(["variant", "steps"])["success"].mean()
        extra = {"validation_by_steps": {v: {int(k): 100 * float(val[v, k]) for k in grid} for v in variants},
                 "cells_last_step": json.loads(last.to_json(orient="records")),
                 "efficiency_last_step": [efficiency(last, t, p, variants) for t in meta["tasks"] for p in PROBS]}
    target = make_target(out, meta)
    budget = (f"Batch 64; each run's steps chosen from {grid} on the validation split (positions and masks of "
              f"MT1(task, seed 2000 + s), {meta['val_episodes']} episodes a p, p = 0.5 and 1.0 pooled; the "
              f"checkpoints of one {max(grid)}-step run at a constant lr; ties to the fewest steps), the same grid "
              "for every variant"
              if grid else f"{meta['steps']} steps at batch 64 for every variant")
    lines = [f"# Offline transfer to held-out tasks (`{target}`)\n",
             f"Command: `{meta['command']}`. "
             + ("Pretrained: " if "transfer" in variants else
                "Recipe (its default-seed checkpoint, not adapted in this run): ")
             + f"`{meta['pretrained']}` ({meta['settings']['candidate']}: "
             f"{len(meta['settings']['pretraining_tasks'])} {source} tasks; {meta['settings']}). "
             f"Held-out tasks: {', '.join(meta['tasks'])} (never in "
             f"pretraining). {budget}; seeds {meta['seeds']}; "
             f"{meta['episodes']} test episodes a cell (the test split: seed 1000 + s), iid dropout. Machine: "
             f"{meta['machine']['cpu']}, {meta['machine']['cores']} cores; wall time {meta['wall_time_s'] / 60:.1f} "
             "min (this run; runs already in the work dir are reused, not retrained). Nothing was chosen on these "
             "cells.\n",
             *([f"Beliefs of other pretraining seeds (variant: checkpoint): {meta['belief_seeds']}.\n"]
               if meta.get("belief_seeds") else []),
             "Success (%) [Wilson 95%], pooled over seeds:\n",
             "| task | p | variant | " + " | ".join(f"N={n}" for n in meta["demos"]) + " |",
             "|---|---|---|" + "---|" * len(meta["demos"])]
    for task in meta["tasks"]:
        for p in PROBS:
            for v in variants:
                row = cells[(cells.task == task) & (cells.p == p) & (cells.variant == v)].set_index("demos")
                lines.append(f"| {task} | {p:.1f} | {v} | " + " | ".join(
                    f"{row.loc[n, 'success']:.0f} [{row.loc[n, 'low']:.0f}-{row.loc[n, 'high']:.0f}]"
                    for n in meta["demos"]) + " |")
    if grid:
        lines += ["", f"Steps chosen on the validation split, per seed ({'/'.join(f's{s}' for s in meta['seeds'])}):\n",
                  "| task | variant | " + " | ".join(f"N={n}" for n in meta["demos"]) + " |",
                  "|---|---|" + "---|" * len(meta["demos"])]
        chosen = records.groupby(["task", "variant", "demos", "seed"])["steps"].first()
        for task in meta["tasks"]:
            for v in variants:
                lines.append(f"| {task} | {v} | " + " | ".join(
                    "/".join(str(chosen[task, v, n, s]) for s in meta["seeds"]) for n in meta["demos"]) + " |")
    lines += ["", "Sample efficiency: demos to reach 90% of the from-scratch plateau (its best over the N grid); "
              "the target is a ratio scratch / transfer >= 2 at p = 0.5 on at least three held-out tasks.\n",
              *efficiency_lines(eff, transfers)]
    if grid:
        lines += ["", "Validation success (%) at each grid point, pooled over every run of a variant (tasks, N, seeds "
                  "and both p):\n", "| variant | " + " | ".join(f"{k} steps" for k in grid) + " |",
                  "|---|" + "---|" * len(grid),
                  *(f"| {v} | " + " | ".join(f"{extra['validation_by_steps'][v][k]:.1f}" for k in grid) + " |"
                    for v in variants)]
        lines += ["", f"The same runs at the grid's largest step count, {max(grid)}, for every run (no choice; "
                  "the test split), for what the validation choice bought:\n",
                  *efficiency_lines(extra["efficiency_last_step"], transfers)]
    write_text_atomic(out / "summary.md", "\n".join(lines) + "\n")
    write_text_atomic(out / "summary.json", json.dumps({**meta, "cells": json.loads(cells.to_json(orient="records")),
                                                        "efficiency": eff, **extra}, indent=1) + "\n")
    fig, axes = plt.subplots(len(meta["tasks"]), len(PROBS), figsize=(4 * len(PROBS), 3 * len(meta["tasks"])),
                             squeeze=False)
    for i, task in enumerate(meta["tasks"]):
        for j, p in enumerate(PROBS):
            ax = axes[i][j]
            for v in variants:
                row = cells[(cells.task == task) & (cells.p == p) & (cells.variant == v)].sort_values("demos")
                ax.plot(row.demos, row.success, marker="o", label=v)
                ax.fill_between(row.demos, row.low, row.high, alpha=0.15)
            ax.set_xscale("log")
            ax.set_title(f"{task}, p = {p}")
            ax.set_xlabel("demos of the new task")
            ax.set_ylabel("success (%)")
            ax.set_ylim(-5, 105)
    axes[0][0].legend()
    fig.tight_layout()
    savefig_atomic(fig, out / "fig_transfer.png", dpi=100)


def _shown(path: Path) -> str:
    """A path as the result files record it, links resolved (a checkpoint's last/ is its step): relative to the
    repository when inside it, or inside its outputs/ or results/ where those are links to elsewhere."""
    path = path.resolve()
    for base, shown in ((ROOT.resolve(), ""), *(((ROOT / d).resolve(), f"{d}/") for d in ("outputs", "results"))):
        if path.is_relative_to(base):
            return shown + str(path.relative_to(base))
    return str(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--belief", choices=[*TUNED_BELIEFS, *WIDE_BELIEFS, *CROSS_SOURCE], default="tuned5")
    parser.add_argument("--tasks", nargs="+", default=None, help="default: the belief's held-out tasks")
    parser.add_argument("--variants", nargs="+", default=None, help="default: every variant the belief has")
    parser.add_argument("--demos", nargs="+", type=int, default=[1, 3, 10, 30])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--steps-grid", nargs="+", type=int, default=None,
                        help="choose each run's steps on the validation split instead: one run to the largest, "
                        "checkpointed at every grid point, evaluated there on validation positions at p = 0.5 and "
                        "1.0 pooled; the best checkpoint (ties: fewest steps) is the one tested (replaces --steps)")
    parser.add_argument("--val-episodes", type=int, default=None,
                        help="validation episodes per p, seed and grid point (default 10; with --steps-grid only)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="training and evaluation seeds")
    parser.add_argument("--episodes", type=int, default=20, help="test episodes per cell and seed")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--work-dir", type=Path, default=None,
                        help="default outputs/transfer/<candidate> (outputs/transfer_tcp5/<candidate> for tcp5; "
                        "_steps after transfer with --steps-grid): every belief of one candidate shares its "
                        "from-scratch runs, and a run trained with another candidate's settings is refused")
    parser.add_argument("--out", type=Path, default=None, help="default results/transfer (tuned5), "
                        "results/transfer_wide15 (wide15)")
    parser.add_argument("--candidate", default=None, help="the belief's tuning candidate (membot.evaluation.tuning): "
                        "default, the one make results-tuned chose for MEMBOT-LSTM (Partial-10)")
    parser.add_argument("--belief-seeds", nargs="+", type=int, default=[],
                        help="more beliefs: the same recipe pretrained with these training seeds (tuned beliefs), each "
                        "adapted as the transfer variant is, as variant transfer_b<seed>")
    parser.add_argument("--report-only", action="store_true", help="rewrite the tables and plot from runs.csv")
    args = parser.parse_args()
    if args.steps_grid and min(args.steps_grid) < 1:
        raise SystemExit(f"--steps-grid {args.steps_grid}: step counts must be positive")
    if args.steps_grid and len(set(args.steps_grid)) < 2:
        raise SystemExit(f"--steps-grid {args.steps_grid}: give at least two step counts to choose among "
                         "(one fixed count is --steps)")
    if args.val_episodes is not None and not args.steps_grid:
        raise SystemExit(f"--val-episodes {args.val_episodes}: validation episodes score a --steps-grid's checkpoints; "
                         "without a grid nothing is chosen on the validation split")
    if args.steps_grid:
        args.steps = max(args.steps_grid)
        args.val_episodes = 10 if args.val_episodes is None else args.val_episodes
        if args.val_episodes < 1:
            raise SystemExit(f"--val-episodes {args.val_episodes}: give at least one validation episode a p")
    # a steps grid's runs keep checkpoints the fixed-step runs do not: their own folders
    grid_suffix = "_steps" if args.steps_grid else ""
    default_out = RESULTS / (("transfer" if args.belief == "tuned5" else f"transfer_{args.belief}") + grid_suffix)
    args.out = args.out or default_out
    # the from-scratch rows take the belief's settings: a belief of another tuning run gets its own
    args.work_dir = args.work_dir or (ROOT / "outputs" / (("transfer_tcp5" if args.belief == "tcp5" else "transfer")
                                                          + grid_suffix) / candidate_of(args.belief, args.candidate))
    args.tasks = args.tasks or list(CROSS_SOURCE[args.belief].held_out if args.belief in CROSS_SOURCE else
                                    (*HELD_OUT, *WIDER) if args.belief == "wide36" else HELD_OUT)
    args.variants = args.variants or list(variants_of(args.belief))
    named = {f"transfer_b{s}" for s in args.belief_seeds}
    unknown = [v for v in args.variants if v not in VARIANTS and v not in named]
    if unknown:
        raise SystemExit(f"--variants {unknown}: choose from {list(VARIANTS)}; transfer_b<seed> comes with "
                         "--belief-seeds <seed>")
    args.variants += sorted(named - set(args.variants))
    if "scratch" not in args.variants or not transfers_of(args.variants):
        raise SystemExit(f"--variants {args.variants} needs scratch (the ratio's reference) and a transfer variant")
    if args.report_only:
        meta = {k: v for k, v in json.loads((args.out / "summary.json").read_text()).items()
                if k not in ("cells", "efficiency", "validation_by_steps", "cells_last_step",
                             "efficiency_last_step")}
        report(pd.read_csv(args.out / "runs.csv"), meta, args.out)
        return
    from tqdm.auto import tqdm

    from membot.parallel import job_runner

    start = time.perf_counter()
    pretrained, settings = pretrained_checkpoint(args.belief, args.work_dir, args.candidate)
    check_held_out(args.tasks, settings["pretraining_tasks"])
    ensure_held_out_data(args.tasks)
    beliefs = {f"transfer_b{s}": pretrained_checkpoint(args.belief, args.work_dir, args.candidate, s)[0]
               for s in args.belief_seeds}
    jobs = [(v, t, n, s, args.steps, settings, beliefs.get(v, pretrained), args.work_dir, args.episodes, args.belief,
             args.steps_grid, args.val_episodes)
            for t in args.tasks for n in args.demos for s in args.seeds for v in args.variants]
    rows, val_rows, last_rows = [], [], []
    with job_runner("process", args.workers) as runner:
        for test, val, last in tqdm(runner.map(job, jobs), total=len(jobs), desc="transfer runs"):
            rows += test
            val_rows += val
            last_rows += last
    order = ["task", "demos", "variant", "seed", "p", "episode"]
    records = pd.DataFrame(rows).sort_values(order)
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "runs.csv", records.to_csv(index=False))
    if val_rows:
        write_text_atomic(args.out / "validation.csv",
                          pd.DataFrame(val_rows).sort_values(["steps", *order]).to_csv(index=False))
        write_text_atomic(args.out / "runs_last_step.csv",
                          pd.DataFrame(last_rows).sort_values(order).to_csv(index=False))
    command = "python scripts/transfer.py" + "".join(
        f" --{k} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in
        (("belief", args.belief), ("candidate", settings["candidate"]), ("tasks", args.tasks), ("demos", args.demos),
         *((("steps-grid", args.steps_grid),) if args.steps_grid else (("steps", args.steps),)),
         *((("val-episodes", args.val_episodes),) if args.steps_grid else ()),
         ("seeds", args.seeds), ("episodes", args.episodes),
         ("variants", [v for v in args.variants if not v.startswith("transfer_b")])))
    if args.belief_seeds:
        command += f" --belief-seeds {' '.join(map(str, args.belief_seeds))}"
    if args.out != default_out:
        command += f" --out {_shown(args.out)}"
    meta = {"command": command, "pretrained": _shown(pretrained),
            "settings": settings, "tasks": args.tasks, "demos": args.demos, "steps": args.steps,
            "steps_grid": args.steps_grid, "val_episodes": args.val_episodes,
            "seeds": args.seeds,
            "episodes": args.episodes, "variants": args.variants, "belief": args.belief,
            "belief_seeds": {v: _shown(p) for v, p in beliefs.items()},
            "machine": machine(),
            "wall_time_s": round(time.perf_counter() - start, 1)}
    report(records, meta, args.out)
    print((args.out / "summary.md").read_text())


if __name__ == "__main__":
    main()
