"""``membot tune-dropout``: each method's training settings chosen on the validation split, then the test split.

Every method gets the same budget: the same candidate settings (pretraining steps, learning rate, training-mask
range), each trained once and scored on validation positions and masks (MT1 seed 2000 + s). The best candidate per
method is then trained with each of several training seeds and evaluated on the test split (seed 1000 + s) with many
more episodes, so no test episode informs a choice and no result hangs on one training run. The folder holds the
validation scores, the choice, the test sweep pooled over training seeds, and the issue's targets checked per task.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from membot.evaluation.methods import BOUNDED_LIKELIHOOD, get_method
from membot.evaluation.report import difference_interval, label, ratio_interval, success_intervals
from membot.evaluation.sweep import (
    EvalDropoutConfig,
    collect_missing,
    jobs_machine,
    prepare,
    reused_cells,
    train_and_evaluate_all,
    write_outputs,
)
from membot.evaluation.sweep_training import checkpoint_dir, run_name, train_jobs, train_runs
from membot.parallel import DEFAULT_WORKERS, backend_session, run_on_worker
from membot.paths import aim_suffix
from membot.protocols import METAWORLD_TASKS, TRAIN_SEED, check_aim

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Candidate:
    """One setting of the training knobs every method is tried with."""

    train_steps: int
    lr: float
    policy: dict[str, Any] = field(default_factory=dict)  # MembotConfig overrides (a method's own settings win)

    def describe(self) -> str:
        extra = "".join(f", {k} {v}" for k, v in self.policy.items())
        return f"{self.train_steps} steps, lr {self.lr:g}{extra}"


# the cpu preset first (ties go to the earlier candidate), then one change at a time where MEMBOT falls short: the
# likelihood that stays bounded for actions at +-1 (with the small head init it needs), a wider training-mask range,
# twice the steps, the observer without a_{t-1} as an input (a memoryless row takes none already: the same run
# again); docs/evaluation-notes.md says what each bought
# the settings the no-a_{t-1} candidates share, and the same acting by a draw from the heads
NO_PREV = {**BOUNDED_LIKELIHOOD, "p_mask_max": 0.7, "observer_input_prev_action": False}
NO_PREV_SAMPLE = {**NO_PREV, "action_selection": "sample"}
CANDIDATES: dict[str, Candidate] = {
    "base": Candidate(5000, 3e-4),
    "bounded": Candidate(5000, 3e-4, BOUNDED_LIKELIHOOD),
    "bounded_wide_mask": Candidate(5000, 3e-4, {**BOUNDED_LIKELIHOOD, "p_mask_max": 0.7}),
    "bounded_long": Candidate(10_000, 3e-4, BOUNDED_LIKELIHOOD),
    "bounded_wide_mask_no_prev": Candidate(5000, 3e-4, {**NO_PREV}),
    # twice the steps (docs/evaluation-notes.md says what it bought the full-history GRU)
    "bounded_wide_mask_no_prev_x2": Candidate(10_000, 3e-4, {**NO_PREV}),
    # four times the steps: robomimic's harder tasks see ~10 passes over their demos in 5,000 steps at batch 64
    "bounded_wide_mask_no_prev_x4": Candidate(20_000, 3e-4, {**NO_PREV}),
    # the same training, acting by a draw from the heads instead of their mean (policy.action_selection)
    "bounded_wide_mask_no_prev_sample": Candidate(5000, 3e-4, {**NO_PREV_SAMPLE}),
    # the same trained five times as long: as many passes over 1,000 recorded attempts as 5,000 steps make over 200
    "bounded_wide_mask_no_prev_sample_x5": Candidate(25_000, 3e-4, {**NO_PREV_SAMPLE}),
    # the same with a one-layer encoder (256 wide) in place of the three-layer one: the encoder's depth is a setting
    # the rows with an encoder get to choose, as the others (it does nothing to rows without one)
    "bounded_wide_mask_no_prev_sample_enc1": Candidate(5000, 3e-4, {**NO_PREV_SAMPLE, "encoder_dims": [256]}),
    # the sampled candidate with a_{t-1} fed to the observer again: the one input it differs by
    "bounded_wide_mask_sample": Candidate(5000, 3e-4, {**NO_PREV_SAMPLE, "observer_input_prev_action": True}),
    # robomimic's BC-RNN head: a 5-mode Gaussian mixture, acting by a drawn mode's mean (policy.bc_likelihood=gmm)
    "gmm_wide_mask_no_prev_sample": Candidate(5000, 3e-4, {"bc_likelihood": "gmm", "p_mask_max": 0.7,
                                                           "observer_input_prev_action": False,
                                                           "action_selection": "sample"}),
}
# the candidates a run tries unless told (the MetaWorld runs' five; --candidates names others of the grid)
DEFAULT_CANDIDATES = ("base", "bounded", "bounded_wide_mask", "bounded_long", "bounded_wide_mask_no_prev")
# MEMBOT-LSTM (Partial-10) and every baseline row; full-history observers cost ~5x a step here (docs/evaluation-notes)
TUNE_METHODS = ("membot_lstm_partial10", "memoryless", "memoryless_clean", "memoryless_encoder", "framestack4")
MEMORYLESS = ("memoryless", "memoryless_clean", "memoryless_encoder", "framestack4")


@dataclass
class TuneDropoutConfig:
    methods: list[str] = field(default_factory=lambda: list(TUNE_METHODS))
    tasks: list[str] | None = None  # default: the five MetaWorld tasks, or the robomimic tasks when given
    # robosuite tasks: env name -> a dataset converted by `membot convert robomimic` (eval-dropout's --robomimic);
    # each method is trained per task, on validation placements chosen, on test placements reported
    robomimic: dict[str, str] = field(default_factory=dict)
    robosuite_horizon: int | None = None  # None: robomimic's rollout horizon per task
    # the settings every method is tried with (a config file can name others), and which of them to run
    grid: dict[str, Candidate] = field(default_factory=lambda: dict(CANDIDATES))
    candidates: list[str] | None = None  # None: DEFAULT_CANDIDATES (of a custom grid: all of it), in order
    p: float = 0.5  # the dropout level that is scored and reported (iid and burst), beside p = 1.0
    burst_mean_outage: float = 5.0
    validation_seeds: list[int] = field(default_factory=lambda: [0])
    validation_episodes: int = 20  # per seed
    test_seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3])
    test_episodes: int = 25  # per seed: 100 a cell with four seeds, per training seed
    # each chosen setting is trained once per training seed for the test split, whose cells pool their episodes
    # (candidates are scored on validation at the first validation_train_seeds of them; the first is the default)
    train_seeds: list[int] = field(default_factory=lambda: [TRAIN_SEED, TRAIN_SEED + 1, TRAIN_SEED + 2])
    # how many of train_seeds (the first ones) train every candidate for the validation split, whose cells pool
    # their episodes: on a task where one training seed says little, several choose the setting. The chosen
    # setting's runs at those seeds serve the test split as they are
    validation_train_seeds: int = 1
    batch_size: int = 64
    demo_episodes: int | None = None  # unset: an existing dataset's own count (collected: the cpu preset's 60)
    # default local/metaworld_standard (expert_aim=tcp: ..._tcp; other tasks than the cpu preset's: named by them)
    dataset_repo_id: str | None = None
    dataset_root: str | None = None
    # what the demos' reach experts steer onto the goal: hand (MetaWorld's as shipped) | tcp (what success measures)
    expert_aim: str = "hand"
    output_dir: str = "results/eval_dropout/tuned"
    work_dir: str | None = None  # default outputs/tune_dropout (expert_aim=tcp: outputs/tune_dropout_tcp)
    workers: int = DEFAULT_WORKERS
    backend: str = "process"  # process | ray (membot.parallel); the sweeps' jobs run there
    ray_address: str | None = None
    num_envs: int = 10
    progress: bool = True

    def __post_init__(self) -> None:
        if self.tasks is None:
            self.tasks = list(self.robomimic) if self.robomimic else list(METAWORLD_TASKS)
        if self.candidates is None:
            default = [n for n in DEFAULT_CANDIDATES if n in self.grid]
            self.candidates = default if set(self.grid) >= set(DEFAULT_CANDIDATES) else list(self.grid)
        unknown = sorted(set(self.candidates) - set(self.grid))
        if unknown:
            raise ValueError(f"candidates {unknown} are unknown; choose from {list(self.grid)}")
        if not self.candidates:
            raise ValueError("candidates is empty")
        for m in self.methods:
            kind = get_method(m).lerobot_type  # tuning trains each candidate; LeRobot's own policies train elsewhere
            if kind:
                raise ValueError(f"method {m!r} is LeRobot's {kind} policy, which tune-dropout "
                                 "does not train: compare its checkpoint with membot eval-dropout --checkpoints")
        if not 0.0 < self.p < 1.0:
            raise ValueError(f"p={self.p} must be in (0, 1): it is compared with p = 1.0")
        for name in ("validation_seeds", "test_seeds", "train_seeds"):
            if not getattr(self, name):
                raise ValueError(f"{name} is empty")
        if len(set(self.train_seeds)) != len(self.train_seeds):
            raise ValueError(f"train_seeds={self.train_seeds} repeats a seed")
        if not 1 <= self.validation_train_seeds <= len(self.train_seeds):
            raise ValueError(f"validation_train_seeds={self.validation_train_seeds} must be between 1 and "
                             f"len(train_seeds)={len(self.train_seeds)}")
        if self.train_seeds[0] != TRAIN_SEED:
            raise ValueError(f"train_seeds={self.train_seeds} must start with {TRAIN_SEED}, the training seed the "
                             "validation split scored the candidates with")
        check_aim(self.expert_aim)
        if self.work_dir is None:
            self.work_dir = "outputs/tune_dropout" + aim_suffix(self.expert_aim)

    def sweep(self, split: str, **kw: Any) -> EvalDropoutConfig:
        """The eval-dropout run both stages share: standard protocol, iid and burst at p and 1.0."""
        return EvalDropoutConfig(
            preset="cpu", split=split, methods=list(self.methods), tasks=list(self.tasks), modes=["iid", "burst"],
            obs_probs=[self.p, 1.0], burst_obs_probs=[self.p, 1.0], burst_mean_outage=self.burst_mean_outage,
            batch_size=self.batch_size, demo_episodes=self.demo_episodes, dataset_repo_id=self.dataset_repo_id,
            dataset_root=self.dataset_root, expert_aim=self.expert_aim, robomimic=dict(self.robomimic),
            robosuite_horizon=self.robosuite_horizon, workers=self.workers, backend=self.backend,
            ray_address=self.ray_address, num_envs=self.num_envs, progress=self.progress, **kw)

    def validation_sweep(self, name: str, train_seed: int = TRAIN_SEED) -> EvalDropoutConfig:
        """Candidate ``name``'s validation run at ``train_seed`` (its checkpoints in the candidate's work folder, which
        the test split reuses; its cells in ``validation/``, or ``validation_train_seed_<k>/`` for another seed)."""
        c = self.grid[name]
        work = Path(self.work_dir) / name
        out = work / ("validation" if train_seed == TRAIN_SEED else f"validation_train_seed_{train_seed}")
        return self.sweep("validation", seeds=list(self.validation_seeds), episodes=self.validation_episodes,
                          train_steps=c.train_steps, lr=c.lr, policy_overrides=dict(c.policy), work_dir=str(work),
                          train_seed=train_seed, output_dir=str(out),
                          selection_note=f"candidate `{name}` ({c.describe()})")

    @property
    def scoring_seeds(self) -> list[int]:
        """The training seeds whose validation runs score every candidate."""
        return list(self.train_seeds[: self.validation_train_seeds])


def task_scores(records: pd.DataFrame, p: float) -> pd.DataFrame:
    """Per (method, task): success (%) at p = 1.0 and at p (iid, burst), pooled over seeds, and their mean (the
    score a candidate is chosen by)."""
    cells = success_intervals(records)
    wide = cells.pivot_table(index=["method", "task"], columns=["mode", "p"], values="success").reset_index()
    out = pd.DataFrame({"method": wide["method"], "task": wide["task"], "clean": wide[("iid", 1.0)],
                        "iid": wide[("iid", p)], "burst": wide[("burst", p)]})
    out["score"] = out[["clean", "iid", "burst"]].mean(axis=1)
    return out


def choose(scores: dict[str, pd.DataFrame], order: list[str]) -> dict[str, str]:
    """Per method, the candidate with the highest minimum over tasks of the score; ties go to the higher mean, then to
    the candidate listed first."""
    best: dict[str, tuple] = {}
    for rank, name in enumerate(order):
        for method, part in scores[name].groupby("method"):
            key = (part["score"].min(), part["score"].mean(), -rank)
            if method not in best or key > best[method][0]:
                best[method] = (key, name)
    return {m: name for m, (_, name) in best.items()}


def validation_markdown(scores: dict[str, pd.DataFrame], chosen: dict[str, str], cfg: TuneDropoutConfig) -> str:
    seeds = cfg.scoring_seeds
    episodes = len(cfg.validation_seeds) * cfg.validation_episodes * len(seeds)
    pooled = f", pooled over training seeds {', '.join(map(str, seeds))}" if len(seeds) > 1 else ""
    lines = [f"# Validation split: the candidates, per method and task ({episodes} episodes a cell{pooled})", "",
             f"Cell: success (%) at p = 1.0 / iid p = {cfg.p} / burst p = {cfg.p} (L = {cfg.burst_mean_outage}). "
             "Score: the minimum over tasks of their mean; the chosen candidate per method is in bold. Validation "
             "positions and masks: MT1(task, seed = 2000 + s); the test split (1000 + s) chose nothing.", "",
             "| method | candidate | settings | " + " | ".join(cfg.tasks) + " | min score |",
             "|---|---|---|" + "---|" * len(cfg.tasks) + "---|"]
    for method in cfg.methods:
        for name in cfg.candidates:
            part = scores[name][scores[name]["method"] == method].set_index("task")
            cells = [f"{part.loc[t, 'clean']:.0f} / {part.loc[t, 'iid']:.0f} / {part.loc[t, 'burst']:.0f}"
                     for t in cfg.tasks]
            mark = "**" if chosen[method] == name else ""
            lines.append(f"| {label(method)} | {mark}{name}{mark} | {cfg.grid[name].describe()} | "
                         + " | ".join(cells) + f" | {mark}{part['score'].min():.1f}{mark} |")
    return "\n".join(lines) + "\n"


# the issues' success targets at p = 1.0: 95 on every task, except robomimic's Square, where the issue asks for 80
# (robomimic's BC-RNN gets ~84 on its PH demos)
SUCCESS_TARGET = 95
TASK_SUCCESS_TARGETS = {"NutAssemblySquare": 80}


def success_target(task: str) -> int:
    """The success target at p = 1.0 for ``task``."""
    return TASK_SUCCESS_TARGETS.get(task, SUCCESS_TARGET)


def targets(records: pd.DataFrame, p: float, membot: list[str]) -> dict[str, Any]:
    """The issue's per-task targets on the test records: for each MEMBOT row, the minimum over tasks of success at
    p = 1.0 and of retention success(p)/success(1.0) (episodes pooled over seeds and training seeds) under iid and
    burst dropout, and per task whether it is worse at p = 1.0 than the best memoryless row: worse when the 95%
    interval of the difference (Newcombe's, from the two Wilson intervals) lies below 0. The rule before it (the
    row's own interval reaches the other's point estimate) is kept beside it as ``high_reaches_memoryless``. Where the
    records pool several training seeds, each task also gets its figures per training seed and their std. Each
    retention carries its 95% interval (``report.ratio_interval``); the minima carry their task's."""
    cells = success_intervals(records).set_index(["method", "task", "mode", "p"])
    tasks = sorted(records["task"].unique())
    baselines = [m for m in MEMORYLESS if m in set(records["method"])]
    by_seed = (success_intervals_by_train_seed(records) if "train_seed" in records.columns else None)
    out: dict[str, Any] = {}
    for m in membot:
        per_task = {}
        for t in tasks:
            clean = cells.loc[(m, t, "iid", 1.0)]
            row = {"success_1": clean["success"], "low_1": clean["success_low"], "high_1": clean["success_high"]}
            for mode in ("iid", "burst"):
                cell = cells.loc[(m, t, mode, p)]
                row[f"success_{mode}"] = cell["success"]
                row[f"retention_{mode}"] = cell["success"] / clean["success"] if clean["success"] > 0 else 0.0
                if clean["successes"] > 0:  # 95% interval of the ratio (MOVER-R, from the two Wilson intervals)
                    row[f"retention_{mode}_interval"] = list(ratio_interval(
                        int(cell["successes"]), int(cell["episodes"]), int(clean["successes"]),
                        int(clean["episodes"])))
            if by_seed is not None:
                row["train_seeds"] = _per_train_seed(by_seed.loc[(m, t)], p)
                for key in ("success_1", "success_iid", "success_burst", "retention_iid", "retention_burst"):
                    row[f"{key}_std"] = float(np.std([r[key] for r in row["train_seeds"].values()]))
            if baselines:
                best = max(baselines, key=lambda b: cells.loc[(b, t, "iid", 1.0), "success"])
                row["best_memoryless"] = best
                other = cells.loc[(best, t, "iid", 1.0)]
                row["best_memoryless_1"] = other["success"]
                low, high = difference_interval(int(clean["successes"]), int(clean["episodes"]),
                                                int(other["successes"]), int(other["episodes"]))
                row["difference_1"] = [100.0 * low, 100.0 * high]
                row["not_worse_than_memoryless"] = bool(high >= 0.0)
                row["high_reaches_memoryless"] = bool(row["high_1"] >= row["best_memoryless_1"])
            per_task[t] = row
        worst = {mode: min(per_task.values(), key=lambda r, mode=mode: r[f"retention_{mode}"])
                 for mode in ("iid", "burst")}
        out[m] = {"tasks": per_task,
                  "min_success_1": min(r["success_1"] for r in per_task.values()),
                  "min_retention_iid": worst["iid"]["retention_iid"],
                  "min_retention_burst": worst["burst"]["retention_burst"],
                  # the interval of the task that gives each minimum (absent where its p = 1.0 cell never succeeds)
                  **{f"min_retention_{mode}_interval": worst[mode][f"retention_{mode}_interval"]
                     for mode in ("iid", "burst") if f"retention_{mode}_interval" in worst[mode]},
                  "not_worse_than_memoryless_every_task": all(r.get("not_worse_than_memoryless", True)
                                                              for r in per_task.values()),
                  "high_reaches_memoryless_every_task": all(r.get("high_reaches_memoryless", True)
                                                            for r in per_task.values())}
        if by_seed is not None:  # the same minima for each training run alone
            seeds = list(next(iter(per_task.values()))["train_seeds"])
            out[m]["per_train_seed"] = {
                k: {f"min_{key}": min(r["train_seeds"][k][key] for r in per_task.values())
                    for key in ("success_1", "retention_iid", "retention_burst")} for k in seeds}
    return out


def success_intervals_by_train_seed(records: pd.DataFrame) -> pd.DataFrame:
    """``success_intervals`` of each training seed's episodes, indexed by (method, task, train_seed, mode, p)."""
    parts = [success_intervals(part).assign(train_seed=k) for k, part in records.groupby("train_seed")]
    return pd.concat(parts).set_index(["method", "task", "train_seed", "mode", "p"]).sort_index()


def _per_train_seed(cells: pd.DataFrame, p: float) -> dict[int, dict[str, float]]:
    """Success at p = 1.0 and at p (iid, burst), and retention, of each training seed of one (method, task)."""
    out = {}
    for k in sorted(cells.index.get_level_values("train_seed").unique()):
        clean = cells.loc[(k, "iid", 1.0), "success"]
        row = {"success_1": float(clean)}
        for mode in ("iid", "burst"):
            s = float(cells.loc[(k, mode, p), "success"])
            row[f"success_{mode}"] = s
            row[f"retention_{mode}"] = s / clean if clean > 0 else 0.0
        out[int(k)] = row
    return out


def targets_markdown(result: dict[str, Any], p: float, episodes: int, train_seeds: list[int] | None = None) -> str:
    seeds = train_seeds or []
    pooled = (f", pooled over {len(seeds)} training seeds ({', '.join(map(str, seeds))})" if len(seeds) > 1 else "")
    tasks = sorted({t for r in result.values() for t in r["tasks"]})
    goals = sorted({success_target(t) for t in tasks})
    goal = (f"target {goals[0]}" if len(goals) == 1
            else "targets " + ", ".join(f"{t} {success_target(t)}" for t in tasks))
    lines = [f"# Targets on the test split (per task, {episodes} episodes a cell{pooled}, minimum over tasks)", "",
             f"Retention: success(p = {p}) / success(p = 1.0), episodes pooled over seeds, with its 95% interval "
             "(MOVER-R, from the two cells' Wilson intervals; it takes them as independent, and they share their "
             "positions, so it errs wide). Not worse than memoryless "
             "at p = 1.0: the 95% interval of the difference from the best memoryless row (Newcombe's hybrid score "
             "interval, from the two Wilson intervals) reaches 0. Beside it, the rule used before 2026-12-15: the "
             "upper end of the row's own Wilson interval reaches the best memoryless row's success.",
             "", f"| method | min success p=1.0 ({goal}) | min retention iid (0.9) | min retention burst (0.7) | "
             "not worse than best memoryless on every task | own interval reaches it on every task |",
             "|---|---|---|---|---|---|"]
    for m, r in result.items():
        every = "yes" if r["not_worse_than_memoryless_every_task"] else "no"
        reaches = "yes" if r["high_reaches_memoryless_every_task"] else "no"
        lines.append(f"| {label(m)} | {r['min_success_1']:.0f} | {_retention(r, 'min_retention_iid')} | "
                     f"{_retention(r, 'min_retention_burst')} | {every} | {reaches} |")
    for m, r in result.items():
        lines += ["", f"## {label(m)}, per task", "",
                  "| task | p=1.0 [95% CI] | iid p | burst p | retention iid | retention burst | best memoryless "
                  "p=1.0 | difference p=1.0 [95% CI] |", "|---|---|---|---|---|---|---|---|"]
        spread = "per_train_seed" in r
        for t, row in r["tasks"].items():
            best = (f"{row['best_memoryless_1']:.0f} ({label(row['best_memoryless'])})"
                    if "best_memoryless" in row else "")
            diff = (f"{row['success_1'] - row['best_memoryless_1']:+.1f} [{row['difference_1'][0]:+.1f} to "
                    f"{row['difference_1'][1]:+.1f}]" if "difference_1" in row else "")
            lines.append(f"| {t} | {row['success_1']:.0f} [{row['low_1']:.0f}-{row['high_1']:.0f}] | "
                         f"{row['success_iid']:.0f} | {row['success_burst']:.0f} | "
                         f"{_retention(row, 'retention_iid', spread)} | {_retention(row, 'retention_burst', spread)} | "
                         f"{best} | {diff} |")
        if spread:
            lines += ["", "Retention: pooled ± std over training seeds. Each training seed alone (success at p = 1.0 "
                      f"/ iid p / burst p, {episodes // len(r['per_train_seed'])} episodes each):", "",
                      "| task | " + " | ".join(f"seed {k}" for k in r["per_train_seed"]) + " |",
                      "|---|" + "---|" * len(r["per_train_seed"])]
            for t, row in r["tasks"].items():
                lines.append(f"| {t} | " + " | ".join(
                    f"{v['success_1']:.0f} / {v['success_iid']:.0f} / {v['success_burst']:.0f}"
                    for v in row["train_seeds"].values()) + " |")
            lines.append("| min retention iid / burst | " + " | ".join(
                f"{v['min_retention_iid']:.3f} / {v['min_retention_burst']:.3f}"
                for v in r["per_train_seed"].values()) + " |")
    return "\n".join(lines) + "\n"


def chosen_runs(cfg: TuneDropoutConfig, chosen: dict[str, str], train_seed: int) -> list[tuple[EvalDropoutConfig,
                                                                                               tuple[str, str | None]]]:
    """Every training run of the chosen settings at ``train_seed``: (its config, (method, robosuite task or None))."""
    out = []
    for m in cfg.methods:
        run = cfg.validation_sweep(chosen[m], train_seed=train_seed)
        out += [(run, job) for job in train_jobs(run) if job[0] == m]
    return out


def _retention(row: dict, key: str, spread: bool = False) -> str:
    """A retention as targets.md prints it: the figure, its 95% interval where known, and its std over training
    seeds where the row pools several."""
    low_high = row.get(f"{key}_interval")
    return (f"{row[key]:.3f}" + (f" [{low_high[0]:.3f}-{low_high[1]:.3f}]" if low_high else "")
            + (f" ± {row[key + '_std']:.3f}" if spread else ""))


def reuse_label(candidate: str, train_seed: int, run: str) -> str:
    """How selection.json names a training run an earlier invocation finished: its candidate, the seed folder the
    sweep keeps it in (none for the default training seed) and the run."""
    return f"{candidate}/{'' if train_seed == TRAIN_SEED else f'train_seed_{train_seed}/'}{run}"


def adopt_demo_episodes(cfg: TuneDropoutConfig, prepared: list[EvalDropoutConfig]) -> None:
    """Left unset, the demos per task are the shared dataset's (``prepare`` read them), so the test sweep records
    what the runs trained on."""
    if cfg.demo_episodes is None and prepared:
        cfg.demo_episodes = prepared[0].demo_episodes


def tune_dropout(cfg: TuneDropoutConfig, command: str = "membot tune-dropout") -> Path:
    """Validation runs of every candidate (resumable: finished checkpoints and cells are reused), the choice, the
    test run of the chosen settings at every training seed, and the targets; returns the output folder."""
    from membot.data.writing import write_text_atomic

    start = time.perf_counter()
    # every candidate's runs and validation cells share one pool: candidates that differ only in how the policy acts
    # (e.g. by the mean or by draws) share one training, and a checkpoint's cells start once it is written, while
    # other candidates still train
    vals = {(name, k): cfg.validation_sweep(name, train_seed=k) for name in cfg.candidates for k in cfg.scoring_seeds}
    log.info("validation: candidates %s at training seed(s) %s, on one pool", list(cfg.candidates), cfg.scoring_seeds)
    val_start = time.perf_counter()
    pool = (cfg.backend, cfg.workers, cfg.ray_address)
    with backend_session(*pool):
        # checked where the jobs run (a Ray driver imports none of their stack), with the runs and cells made by
        # earlier invocations, which this one's wall time does not cover
        prepared = run_on_worker(*pool, prepare, list(vals.values()))
        vals = {key: val for key, (val, _, _) in zip(vals, prepared, strict=True)}
        adopt_demo_episodes(cfg, [val for val, _, _ in prepared])
        trained_before = {key: finished for key, (_, _, finished) in zip(vals, prepared, strict=True)}
        cells_before = {key: reused_cells(val) for key, val in vals.items()}
        if any(missing for _, missing, _ in prepared):  # the MetaWorld demos
            collect_missing(next(iter(vals.values())))
        evaluated, copied = train_and_evaluate_all(list(vals.values()))
        here, device = run_on_worker(*pool, jobs_machine, next(iter(vals.values())))
    reused = [reuse_label(name, k, run) for (name, k), runs in trained_before.items() for run in runs]
    records = dict(zip(vals, evaluated, strict=True))
    shared = {"wall_time_s": round(time.perf_counter() - val_start, 1),
              "wall_time_covers": f"all {len(vals)} validation runs of this tuning, on one pool",
              "backend": cfg.backend, "workers": cfg.workers}
    cells_reused = sum(cells_before.values())
    scores = {}
    for name in cfg.candidates:
        parts = []
        for k in cfg.scoring_seeds:
            val = vals[(name, k)]
            seed_note = f", training seed {k}" if len(cfg.scoring_seeds) > 1 else ""
            timing = {**shared, "reused_checkpoints": trained_before[(name, k)],
                      "reused_cells": cells_before[(name, k)], "device": device}
            folder = write_outputs(val, records[(name, k)], here,
                                   f"{command} (validation, candidate {name}{seed_note})", timing)
            parts.append(pd.read_csv(folder / "episodes.csv"))
        scores[name] = task_scores(pd.concat(parts, ignore_index=True), cfg.p)
    chosen = choose(scores, list(cfg.candidates))
    out, test_reused, test_cells, test_copied = run_test_split(cfg, chosen, command)
    membot = [m for m in cfg.methods if m not in MEMORYLESS]
    seeds = list(cfg.train_seeds)
    episodes = len(cfg.test_seeds) * cfg.test_episodes * len(seeds)
    write_text_atomic(out / "selection.md", validation_markdown(scores, chosen, cfg))
    result = write_targets(out, cfg.p, membot, episodes, seeds)
    selection = {"command": command, "chosen": chosen, "candidates": {n: vars(cfg.grid[n]) for n in cfg.candidates},
                 "validation_scores": {n: json.loads(s.to_json(orient="records")) for n, s in scores.items()},
                 "targets": result, "test_episodes_per_cell": episodes, "train_seeds": seeds,
                 "validation_train_seeds": cfg.scoring_seeds,
                 "wall_time_s": round(time.perf_counter() - start, 1), "reused_checkpoints": reused + test_reused,
                 "reused_cells": cells_reused + test_cells,
                 "copied_checkpoints": [str(Path(f).relative_to(cfg.work_dir)) for f in copied + test_copied]}
    write_text_atomic(out / "selection.json", json.dumps(selection, indent=1) + "\n")
    return out


def write_targets(out: Path, p: float, membot: list[str], episodes: int, train_seeds: list[int]) -> dict[str, Any]:
    """The targets of the test records in ``out/episodes.csv``, written to ``out/targets.md``; returns them. Kept
    apart from the runs so that a rule's change re-renders a committed folder from its own episodes."""
    from membot.data.writing import write_text_atomic

    result = targets(pd.read_csv(out / "episodes.csv"), p, membot)
    write_text_atomic(out / "targets.md", targets_markdown(result, p, episodes, train_seeds))
    return result


def selection_note(cfg: TuneDropoutConfig, chosen: dict[str, str]) -> str:
    """What chose the test run's settings, as every result file states it."""
    note = ("training settings chosen per method on the validation split (MT1 seed 2000 + s) among the candidates "
            + ", ".join(f"{n} ({cfg.grid[n].describe()})" for n in cfg.candidates) + ": "
            + ", ".join(f"{m} -> {chosen[m]}" for m in cfg.methods) + " (selection.md)"
            + ("; demos of MetaWorld's experts with the reach experts steering the TCP onto the goal (expert_aim=tcp)"
               if cfg.expert_aim == "tcp" else ""))
    seeds = list(cfg.train_seeds)
    if len(seeds) > 1:
        note += (f"; each chosen setting trained with training seeds {', '.join(map(str, seeds))} (candidates were "
                 f"scored at {', '.join(map(str, cfg.scoring_seeds))}), and every test cell pools their episodes")
    return note


def run_test_split(cfg: TuneDropoutConfig, chosen: dict[str, str],
                   command: str) -> tuple[Path, list[str], int, list[str]]:
    """Train the chosen settings at the training seeds validation did not use, evaluate every seed's checkpoints
    on the test split, and write the pooled sweep to ``cfg.output_dir``; returns it, the training runs an earlier
    invocation had finished, the cells it had logged, and the run folders copied from a twin (``train_runs``)."""
    note = selection_note(cfg, chosen)
    seeds = list(cfg.train_seeds)
    # the chosen settings' runs at the training seeds validation did not use live beside the candidates' own
    runs = [(run, job) for k in seeds[len(cfg.scoring_seeds):] for run, job in chosen_runs(cfg, chosen, k)]
    start = time.perf_counter()
    pool = (cfg.backend, cfg.workers, cfg.ray_address)
    with backend_session(*pool):
        prepared = run_on_worker(*pool, prepare, [run for run, _ in runs])  # where the jobs run, as above
        adopt_demo_episodes(cfg, [run for run, _, _ in prepared])
        reused = [reuse_label(chosen[m], run.train_seed, run_name(m, t))
                  for (run, (m, t)), (_, _, finished) in zip(runs, prepared, strict=True) if run_name(m, t) in finished]
        if any(missing for _, missing, _ in prepared):  # the MetaWorld demos (robosuite datasets are given)
            collect_missing(runs[0][0])
        copied = train_runs(runs, cfg.backend, cfg.workers, cfg.ray_address, cfg.progress)
        tests, cells = [], 0
        for k in seeds:
            # the checkpoint each method acts with (method@task for a robosuite task: one is trained per task)
            checkpoints = {run_name(m, t): str(checkpoint_dir(run, m, t))
                           for run, (m, t) in chosen_runs(cfg, chosen, k)}
            # test cells are logged per choice: a later choice never reuses cells of other checkpoints
            choice = hashlib.sha256(json.dumps(checkpoints, sort_keys=True).encode()).hexdigest()[:10]
            test = cfg.sweep("test", seeds=list(cfg.test_seeds), episodes=cfg.test_episodes, checkpoints=checkpoints,
                             work_dir=str(Path(cfg.work_dir) / "test" / choice), output_dir=cfg.output_dir,
                             selection_note=note)
            cells += reused_cells(test)
            tests.append((k, test, checkpoints))
        log.info("test split: training seed(s) %s, on one pool", seeds)  # every seed's cells share the workers
        evaluated, _ = train_and_evaluate_all([test for _, test, _ in tests])
        parts = [part.assign(train_seed=k) for (k, _, _), part in zip(tests, evaluated, strict=True)]
        # the machine and device the jobs ran on, read where they ran
        here, device = run_on_worker(*pool, jobs_machine, tests[0][1])
    records = pd.concat(parts, ignore_index=True)
    if len(seeds) == 1:
        records = records.drop(columns="train_seed")
    timing = {"wall_time_s": round(time.perf_counter() - start, 1), "reused_cells": cells,
              "backend": cfg.backend, "workers": cfg.workers, "device": device, "train_seeds": seeds,
              "test_checkpoints": {str(k): checkpoints for k, _, checkpoints in tests}}
    return write_outputs(tests[0][1], records, here, command, timing), reused, cells, copied
