"""``make eval-dropout`` / ``membot eval-dropout``: success and return against observation probability p.

From nothing to tables in one command: collect the demos if the dataset is missing, pretrain every method whose
checkpoint is missing (through ``membot train``, with step progress), evaluate the cells (method x task x mode x p x
seed) that are not finished, then write the per-episode records, a summary JSON, Markdown tables and plots.

Presets set the scale (``membot.evaluation.sweep_config``; fields left unset take the preset's value):

* ``demo`` (``make demo``, about 2 minutes on 2 cores) shows the point: MEMBOT holding its success at p = 0.5 on
  two tasks where a memoryless policy with the same encoder collapses;
* ``small``: a minute or two, for quick checks;
* ``cpu``: the largest matrix this project has run on a 2-core machine;
* ``full``: ``docs/protocol.md``'s scale (100 episodes per seed, the paper's 10,000 training steps).

Every output names the scale it ran at.

Resumable: each finished cell is appended to ``cells.jsonl`` in the run folder; a rerun skips those cells
(and finished checkpoints). Deterministic: masks and goal positions depend only on (seed, episode), and
policies act with their mean action.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from contextlib import ExitStack, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm.auto import tqdm

from membot.evaluation.methods import EXPERT
from membot.evaluation.sweep_config import EvalDropoutConfig, checked, resolve_device
from membot.evaluation.sweep_training import (
    Copy,
    Run,
    checkpoint_dir,
    copy_runs,
    finished_training,
    log_pretraining,
    plan_training,
    pretrain_bar,
    run_dir,
    train_jobs,
    train_one,
)
from membot.parallel import backend_session, counted_bar, job_runner, run_on_worker
from membot.protocols import get_protocol

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------------------ data
def dataset_location(cfg: EvalDropoutConfig) -> tuple[Path, bool]:
    """The run's MetaWorld dataset folder (``dataset_root``, else LeRobot's home for its repo id) and whether a
    LeRobot dataset is there (its meta/info.json)."""
    from membot.data.writing import default_root, holds_dataset

    root = Path(cfg.dataset_root) if cfg.dataset_root else default_root(cfg.dataset_repo_id)
    return root, holds_dataset(root)


def ensure_dataset(cfg: EvalDropoutConfig, start_method: str | None = None,
                   on_episode: Callable[[int], None] | None = None) -> Path:
    """The run's MetaWorld dataset: an existing one checked against the run, a missing one collected (its expert
    processes started by ``start_method``, ``on_episode`` told each episode written: ``collect_metaworld``)."""
    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
    from membot.data.writing import MEMBOT_META, read_membot_meta

    root, exists = dataset_location(cfg)
    if exists:
        demos = _dataset_demos(cfg.dataset_repo_id, root)
        missing = sorted(set(cfg.metaworld_tasks) - set(demos))
        if missing:
            raise ValueError(f"dataset {cfg.dataset_repo_id} at {root} has no demos of {missing}: name another "
                             "--dataset_repo_id (missing datasets are collected) or collect these tasks into it")
        _check_dataset_sensors(cfg, root)
        _check_dataset_demos(cfg, root, demos)
        # what our collector recorded; a LeRobot dataset made elsewhere has none, and its expert is its own
        if (root / MEMBOT_META).is_file():
            _check_dataset_expert(cfg, root, read_membot_meta(root))
        return root
    log.info("dataset %s is missing: collecting it", cfg.dataset_repo_id)
    return collect_metaworld(CollectMetaWorldConfig(
        protocol=cfg.protocol, tasks=list(cfg.metaworld_tasks), episodes=cfg.demo_episodes, repo_id=cfg.dataset_repo_id,
        root=str(root), progress=cfg.progress, cameras=list(cfg.cameras), image_size=cfg.image_size,
        state=cfg.state, expert_aim=cfg.expert_aim, start_method=start_method), on_episode=on_episode)


def collect_missing(cfg: EvalDropoutConfig) -> None:
    """Collect the run's missing MetaWorld dataset where the jobs run. The pool's driver collects it itself (its
    forked workers would not be allowed children). On Ray one task collects it, its expert processes spawned, since
    a Ray worker's threads make forking unsafe; the driver shows its episodes on a bar."""
    if cfg.backend != "ray":
        ensure_dataset(cfg)
        return
    log.info("dataset %s is missing: collecting it on a Ray worker", cfg.dataset_repo_id)
    total = len(cfg.metaworld_tasks) * cfg.demo_episodes
    with job_runner(cfg.backend, cfg.workers, cfg.ray_address, slots=1 if cfg.progress else 0) as runner, \
            counted_bar(runner, total, "collect metaworld", "ep", cfg.progress) as counts:
        for _ in runner.map(_collect_job, [(cfg, counts)]):
            pass


def _collect_job(args: tuple[EvalDropoutConfig, Any]) -> str:
    cfg, counts = args
    on_episode = None if counts is None else (lambda n: counts.set(0, n))
    return str(ensure_dataset(cfg, start_method="spawn", on_episode=on_episode))


def _check_dataset_demos(cfg: EvalDropoutConfig, root: Path, demos: dict[str, int]) -> None:
    """The run records the demos per task it trains on (every episode of the dataset): an existing dataset
    (``demos``: its episodes per task) sets them when the run left ``demo_episodes`` unset, and refuses a run that
    named another count, or a dataset whose tasks hold different counts (one figure could not say what it trained
    on)."""
    counts = sorted(set(demos.values()))
    if len(counts) > 1:
        raise ValueError(f"dataset {cfg.dataset_repo_id} at {root} holds {counts[0]}-{counts[-1]} demos per task "
                         f"({demos}), but a sweep trains on every episode and records one count per task: keep the "
                         f"first N of each task in a new dataset (membot combine --sources='{{name: {root}}}' "
                         "--episodes_per_task=N --repo_id=...) and name that one")
    have = counts[0]
    if have == cfg.demo_episodes:
        return
    if cfg._demo_episodes_given:
        raise ValueError(f"dataset {cfg.dataset_repo_id} at {root} holds {have} demos per task, but this run asks "
                         f"for demo_episodes={cfg.demo_episodes}: name another --dataset_repo_id (missing datasets "
                         f"are collected) or leave demo_episodes unset (the run then records the dataset's {have})")
    cfg.demo_episodes = have


def _check_dataset_expert(cfg: EvalDropoutConfig, root: Path, ours: dict) -> None:
    """An existing dataset of ours (``ours``: its meta/membot.json) must come from the run's expert aim (datasets
    made before the option: hand)."""
    aim = ours.get("expert_aim", "hand")
    if aim != cfg.expert_aim:
        raise ValueError(f"dataset {cfg.dataset_repo_id} at {root} holds demos of experts aiming the {aim}, but this "
                         f"run asks for expert_aim={cfg.expert_aim!r}: name another --dataset_repo_id (missing "
                         "datasets are collected)")


def _check_dataset_sensors(cfg: EvalDropoutConfig, root: Path) -> None:
    """An existing dataset must have the run's cameras at its image size and its state entries."""
    from membot.data.metaworld import dataset_features

    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    want = {k: v["shape"] for k, v in dataset_features(cfg.cameras, cfg.image_size, cfg.state).items()
            if k == "observation.state" or k.startswith("observation.images.")}
    got = {k: tuple(v["shape"]) for k, v in features.items() if k in want}
    if got != {k: tuple(v) for k, v in want.items()}:
        raise ValueError(f"dataset {cfg.dataset_repo_id} at {root} has {got}, but this run (cameras={cfg.cameras}, "
                         f"image_size={cfg.image_size}, state={cfg.state}) needs {want}: name another "
                         "--dataset_repo_id (missing datasets are collected)")


def _dataset_demos(repo_id: str, root: Path) -> dict[str, int]:
    """Episodes per task name of a dataset, from LeRobot's own metadata (any LeRobot dataset, not only ours)."""
    from collections import Counter

    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id, root=root)
    return dict(Counter(task for tasks in meta.episodes["tasks"] for task in tasks))


# ------------------------------------------------------------------------------------------ evaluation
_WORKER: dict[str, Any] = {}


def _eval_cell(args: tuple[EvalDropoutConfig, tuple]) -> dict:
    return eval_cell(*args)


def eval_cell(cfg: EvalDropoutConfig, cell: tuple, trace: list[dict] | None = None) -> dict:
    """One cell's episodes (its row of the cell log); with ``trace``, every step of them is appended there
    (``run_episodes``). Envs and the policy are kept per worker, keyed by what they hold."""
    import torch

    from membot.dropout import DropoutConfig
    from membot.evaluation.rollout import (
        CheckpointPolicy,
        EnvCache,
        ExpertPolicy,
        RobosuiteEnvCache,
        RobosuiteExpertPolicy,
        check_observation_size,
        eval_options,
        run_episodes,
    )

    method, task, mode, p, seed = cell
    torch.set_num_threads(1)
    protocol = get_protocol(cfg.protocol)
    robosuite = task in cfg.robomimic
    # a worker (or the main process, with one worker) may serve several configs: caches are keyed by what they hold
    cache = (_WORKER.setdefault(("robosuite", cfg.robomimic[task], cfg.robosuite_horizon, cfg.robosuite_dropout),
                                RobosuiteEnvCache({task: cfg.robomimic[task]}, cfg.robosuite_horizon,
                                                  cfg.robosuite_dropout)) if robosuite
             else _WORKER.setdefault(("metaworld", protocol.eval_max_steps, json.dumps(cfg.pixel_env)),
                                     EnvCache(protocol.eval_max_steps, **cfg.pixel_env)))
    envs = cache.get(task, min(cfg.num_envs, cfg.episodes))
    policies = _WORKER.setdefault("policies", {})
    path = None if method == EXPERT else str(checkpoint_dir(cfg, method, task if robosuite else None))
    key = (method, task, path, len(envs))
    if key not in policies:
        policies.clear()  # cells arrive grouped by method and task: keep one policy per worker
        if method == EXPERT:
            policies[key] = RobosuiteExpertPolicy(task, envs) if robosuite else ExpertPolicy(task, cfg.expert_aim)
        else:
            policies[key] = CheckpointPolicy.load(path, task, resolve_device(cfg.device))
            check_observation_size(policies[key].policy, envs[0], path, task)
    dropout = DropoutConfig(mode=mode, p=p, mean_outage=cfg.burst_mean_outage)
    # a policy that samples its actions draws them from the cell's own stream, as its masks are: same cell, same run
    torch.manual_seed(protocol.eval_position_seed(seed, cfg.split))
    records = run_episodes(policies[key], envs, list(range(cfg.episodes)),
                           eval_options(protocol, seed, dropout, robosuite=robosuite, split=cfg.split), trace)
    return {**_cell_dict((method, task, mode, p, seed), cfg), "checkpoint": checkpoint_id(path),
            "episodes": [dataclasses.asdict(r) for r in records]}


_CHECKPOINT_IDS: dict[tuple, str | None] = {}


def checkpoint_id(path: str | Path | None) -> str | None:
    """The first 16 hex digits of the sha256 of a checkpoint's weights (None for the expert or a missing one): a
    logged cell counts as finished only for the weights it was evaluated with."""
    if path is None:
        return None
    weights = Path(path) / "model.safetensors"
    if not weights.is_file():
        return None
    stat = weights.stat()
    key = (str(weights.resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _CHECKPOINT_IDS:
        with open(weights, "rb") as f:
            _CHECKPOINT_IDS[key] = hashlib.file_digest(f, "sha256").hexdigest()[:16]
    return _CHECKPOINT_IDS[key]


def _cell_checkpoint(cfg: EvalDropoutConfig, method: str, task: str) -> str | None:
    if method == EXPERT:
        return None
    return checkpoint_id(checkpoint_dir(cfg, method, task if task in cfg.robomimic else None))


def _cell_key(row: dict) -> tuple:
    # cells logged before splits existed were all on the test split; a pixel run's two camera_dropout settings share
    # one work_dir (its checkpoints), so a cell names its setting, and a robosuite cell its dropout group, except at
    # p = 1.0, where nothing drops in any setting and one cell serves all
    p = round(float(row["p"]), 4)
    return (row["method"], row["task"], row["mode"], p, int(row["seed"]), row.get("split", "test"),
            row.get("camera_dropout", "all") if p < 1.0 else "all",
            row.get("robosuite_dropout", "all") if p < 1.0 else "all")


def _cell_dict(cell: tuple, cfg: EvalDropoutConfig) -> dict:
    return {**dict(zip(("method", "task", "mode", "p", "seed"), cell, strict=True)), "split": cfg.split,
            **({"camera_dropout": cfg.camera_dropout} if cfg.cameras else {}),
            **({"robosuite_dropout": cfg.robosuite_dropout} if cell[1] in cfg.robomimic else {})}


def read_cells(path: Path) -> list[dict]:
    """Finished cells of the log; a line cut short by a crash is ignored (its cell runs again)."""
    rows = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def _finished_cells(cfg: EvalDropoutConfig, rows: list[dict]) -> dict[tuple, dict]:
    """The logged cells that count as finished for this config, by cell key: its episode count, and evaluated with
    the weights its method's checkpoint holds now (a cell logged before a checkpoint was retrained runs again)."""
    return {_cell_key(r): r for r in rows if len(r["episodes"]) == cfg.episodes
            and r.get("checkpoint") == _cell_checkpoint(cfg, r["method"], r["task"])}


def reused_cells(cfg: EvalDropoutConfig) -> int:
    """How many of this config's cells its work folder's log already holds (what an invocation does not run)."""
    finished = _finished_cells(cfg, read_cells(Path(cfg.work_dir) / "cells.jsonl"))
    return sum(_cell_key(_cell_dict(c, cfg)) in finished for c in cfg.run_cells())


def _cell_log(work_dir: Path) -> tuple[Path, list[dict]]:
    """The cell log of a work folder and its rows, the line a crash cut short dropped first (so that appending
    after it is safe)."""
    log_path = work_dir / "cells.jsonl"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    finished = read_cells(log_path)
    if log_path.is_file() and len(finished) != len(log_path.read_text().splitlines()):
        tmp = log_path.with_suffix(".partial")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in finished))
        os.replace(tmp, log_path)
    return log_path, finished


def _sweep_job(job: tuple[str, tuple, int]) -> tuple[str, Any, int]:
    """A pretraining run (``"train"``: its index among the runs), then the runs that copy it (``copy_run``), or a
    cell (``"cell"``: its log row), for the one pool that runs both (``train_and_evaluate_all``); the tag (the run's
    index, or the cell's config's) comes back."""
    kind, args, tag = job
    if kind == "train":
        *run, copies = args
        train_one(tuple(run))
        copy_runs(copies)
        return kind, None, tag
    return kind, _eval_cell(args), tag


@dataclass
class SweepPlan:
    """The training that configs need, planned where the jobs run (``_plan_sweep``): the runs to train, in the order
    to start them; the runs that copy one of those once it is written; the run folders made by copying (now or
    then); and each config's ``checkpoints`` as its ``check`` resolved them."""

    todo: list[Run]
    copy_after: dict[Path, list[Copy]]
    copied: list[str]
    checkpoints: list[dict[str, str]]


def _plan_sweep(cfgs: list[EvalDropoutConfig]) -> SweepPlan:
    """``train_and_evaluate_all``'s training plan (``plan_training``), with the copies whose source is finished
    made now. Under Ray it runs on a worker."""
    todo, copies = plan_training([(checked(c), job) for c in cfgs for job in train_jobs(c)])
    training = {run_dir(c, *job) for c, job in todo}
    copy_after: dict[Path, list[Copy]] = {}
    for copy in copies:
        if copy[2] in training:
            copy_after.setdefault(copy[2], []).append(copy)
    copy_runs([copy for copy in copies if copy[2] not in training])
    return SweepPlan(todo, copy_after, [str(run_dir(c, *job)) for c, job, _ in copies], [c.checkpoints for c in cfgs])


def train_and_evaluate(cfg: EvalDropoutConfig) -> pd.DataFrame:
    """Train every checkpoint the work folder lacks and run every unfinished cell, on one pool; returns all
    per-episode records of this config's cells (``train_and_evaluate_all`` for one config)."""
    return train_and_evaluate_all([cfg])[0][0]


def train_and_evaluate_all(cfgs: list[EvalDropoutConfig]) -> tuple[list[pd.DataFrame], list[str]]:
    """Train every checkpoint the configs' work folders lack and run every unfinished cell of every config, all on
    one pool; returns each config's per-episode records and the run folders made by copying a twin (``train_runs``).
    A checkpoint's cells start as soon as it is written, so a worker that finishes a short training evaluates while
    a longer one still trains: the same cells, logs and records as training first and evaluating after, config by
    config. With every checkpoint there (or given), it only evaluates. The configs share one backend and workers.
    Under Ray this process only submits jobs and logs cells: the planning runs on a worker (``_plan_sweep``)."""
    pools = {(c.backend, c.workers, c.ray_address) for c in cfgs}
    if len(pools) != 1:
        raise ValueError(f"configs run on one pool, so they must share backend, workers and ray_address: {pools}")
    backend, workers, address = pools.pop()
    plan = run_on_worker(backend, workers, address, _plan_sweep, cfgs)
    for c, resolved in zip(cfgs, plan.checkpoints, strict=True):
        c.checkpoints, c._checked = resolved, True
    todo, copy_after = plan.todo, plan.copy_after
    folders_of = [{job: run_dir(c, *job) for job in train_jobs(c)} for c in cfgs]
    # run folders whose checkpoints are not written yet: the runs to train and the runs that copy them
    waiting = {run_dir(c, *job) for c, job in todo} | {run_dir(c, *job) for copies in copy_after.values()
                                                        for c, job, _ in copies}
    # cells by the run folder they wait for (None: their checkpoint is there now, or given, or the expert acts)
    cells_of: dict[Path | None, list[tuple[int, tuple]]] = {}
    for k, (cfg, folder_of) in enumerate(zip(cfgs, folders_of, strict=True)):
        for c in cfg.run_cells():
            folder = folder_of.get((c[0], c[1] if c[1] in cfg.robomimic else None))
            cells_of.setdefault(folder if folder in waiting else None, []).append((k, c))
    # each work folder's cell log and its rows, read once (configs may share a work folder, so its log)
    logs = dict(_cell_log(work) for work in dict.fromkeys(Path(c.work_dir) for c in cfgs))
    log_of = [Path(c.work_dir) / "cells.jsonl" for c in cfgs]
    done: list[dict[tuple, dict]] = [{} for _ in cfgs]

    def unfinished(cells: list[tuple[int, tuple]]) -> list[tuple[str, tuple, int]]:
        """Cells whose checkpoint is written that their log lacks (a logged cell counts for the weights it used)."""
        jobs = []
        for k in sorted({k for k, _ in cells}):
            keys = {_cell_key(_cell_dict(c, cfgs[k])): c for j, c in cells if j == k}
            done[k].update(_finished_cells(cfgs[k], [r for r in logs[log_of[k]] if _cell_key(r) in keys]))
            jobs += [("cell", (cfgs[k], c), k) for key, c in keys.items() if key not in done[k]]
        return jobs

    copied = plan.copied
    first = unfinished(cells_of.pop(None, []))
    if not todo and not first:
        return [_records(c, d) for c, d in zip(cfgs, done, strict=True)], copied
    progress = cfgs[0].progress
    if todo:
        log_pretraining(todo, backend)
    slots = len(todo) if progress else 0
    with (job_runner(backend, workers, address, slots=slots) as runner,
          pretrain_bar(runner, todo, progress) if todo else nullcontext() as counts,
          ExitStack() as files):
        handles = {path: files.enter_context(open(path, "a")) for path in logs}
        cells_bar = tqdm(total=len(first), desc="eval-dropout cells", disable=not progress)

        def then(result: tuple[str, Any, int]) -> list[tuple[str, tuple, int]]:
            kind, _, index = result
            if kind != "train":
                return []
            c, job = todo[index]
            folder = run_dir(c, *job)
            ready = [folder] + [run_dir(copy, *copy_job) for copy, copy_job, _ in copy_after.get(folder, [])]
            waiting.difference_update(ready)
            more = unfinished([cell for f in ready for cell in cells_of.pop(f, [])])
            cells_bar.total += len(more)
            cells_bar.refresh()
            return more

        trains = [("train", (c, job, i, counts, copy_after.get(run_dir(c, *job), [])), i)
                  for i, (c, job) in enumerate(todo)]
        for kind, value, k in runner.map_then(_sweep_job, trains + first, then):
            if kind == "cell":
                handle = handles[log_of[k]]
                handle.write(json.dumps(value) + "\n")
                handle.flush()
                done[k][_cell_key(value)] = value
                cells_bar.update()
        cells_bar.close()
    return [_records(c, d) for c, d in zip(cfgs, done, strict=True)], copied


def _records(cfg: EvalDropoutConfig, done: dict[tuple, dict]) -> pd.DataFrame:
    """Every per-episode record of the config's cells, from the finished cells by key."""
    rows = []
    for c in cfg.cells():
        cell = done[_cell_key(_cell_dict(cfg.source_cell(c), cfg))]
        rows += [{"method": cell["method"], "task": cell["task"], "mode": c[2], "p": cell["p"],
                  "seed": cell["seed"], **e} for e in cell["episodes"]]
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------------------ outputs
def write_outputs(cfg: EvalDropoutConfig, records: pd.DataFrame, machine: dict, command: str,
                  timing: dict | None = None) -> Path:
    """Everything lands in a staging folder first and replaces ``output_dir`` only when complete."""
    import shutil

    from membot.data.writing import staging_dir, write_text_atomic
    from membot.evaluation.report import (
        intervals_markdown,
        method_table,
        paper_comparison,
        plot_success,
        plot_sweep,
        summarize,
        tables_markdown,
    )

    out = Path(cfg.output_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = staging_dir(out)
    try:
        summary = summarize(records)
        records.to_csv(stage / "episodes.csv", index=False)
        summary.to_csv(stage / "summary.csv", index=False)
        meta = {"command": command, "scale": cfg.scale(), "machine": machine, **(timing or {}),
                "selection": cfg.selection_note,
                "metrics": "success (%) and return per seed, then mean/std over seeds; degradation and retention "
                           "per seed against p=1.0 (docs/protocol.md)",
                "summary": json.loads(summary.to_json(orient="records"))}
        (stage / "summary.json").write_text(json.dumps(meta, indent=1) + "\n")
        base = get_protocol(cfg.protocol).eval_position_seed(0, cfg.split)
        header = (f"# eval-dropout, {cfg.protocol} protocol, preset `{cfg.preset}`, {cfg.split} split\n\n"
                  f"Split: {cfg.split} (positions and masks of MT1(task, seed={base} + s)); "
                  f"{cfg.selection_note}.\n\n"
                  f"Command: `{command}`. Scale: {len(cfg.seeds)} seeds x {cfg.episodes} episodes per cell, "
                  + (f"{cfg.train_steps} pretraining steps (batch {cfg.batch_size}, full-history batch "
                     f"{cfg._full_history_batch_size()}, lr {cfg.lr:g}"
                     + "".join(f", {k} = {v}" for k, v in cfg.policy_overrides.items()) + "), "
                     if train_jobs(cfg) else "no pretraining here (every method acts a given checkpoint), ")
                  + f"burst L = {cfg.burst_mean_outage}. "
                  + (f"Given checkpoints (trained elsewhere, not by these settings): {sorted(cfg.checkpoints)}. "
                     if cfg.checkpoints else "")
                  + (f"Pixels: cameras {cfg.cameras} at {cfg.image_size}x{cfg.image_size}, state `{cfg.state}`, "
                     f"outages hide {'each camera on its own (the state stays)' if cfg.camera_dropout == 'cameras'
                                     else 'every sensor together'}; methods train with a mask per sensor. "
                     if cfg.cameras else "")
                  + _robosuite_pixels_note(cfg)
                  + f"Machine: {machine.get('cpu')}, {machine.get('cores')} cores."
                  + (f" Wall time: {timing['wall_time_s'] / 60:.1f} min" if timing else "")
                  + (f" ({timing['wall_time_covers']})" if timing and "wall_time_covers" in timing else "")
                  + ("." if timing else "") + "\n")
        for name, text in tables_markdown(summary, header).items():
            (stage / name).write_text(text)
        (stage / "table_intervals.md").write_text(f"{header}\n{intervals_markdown(records)}")
        # the paper's rows are state policies: a pixel run is another protocol and gets no comparison
        comparison = None if cfg.cameras else paper_comparison(summary, header)
        if comparison:
            (stage / "comparison_paper.md").write_text(comparison)
        plot_sweep(summary, stage, f"{cfg.protocol} protocol ({cfg.preset})")
        plot_success(records, stage, f"{cfg.protocol} protocol ({cfg.preset})")
        for method, task in train_jobs(cfg):  # checkpoints trained here carry their table (model cards show it)
            ckpt = checkpoint_dir(cfg, method, task)
            if ckpt.is_dir():
                write_text_atomic(ckpt / "eval_dropout.md", method_table(summary, method, header))
        if out.exists():
            shutil.rmtree(out)
        os.replace(stage, out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return out


def _robosuite_pixels_note(cfg: EvalDropoutConfig) -> str:
    """What a robosuite run's pixel envs render, for the result files' header ('' for state datasets)."""
    if not cfg.robomimic:
        return ""
    from membot.envs.robosuite import dataset_cameras

    parts = []
    for task, root in cfg.robomimic.items():
        cameras, size = dataset_cameras(root)
        if cameras:
            parts.append(f"{task} cameras {cameras} at {size}x{size}")
    if not parts:
        return ""
    hides = {"cameras": "each camera on its own (the state stays)"}.get(cfg.robosuite_dropout, "every sensor together")
    return (f"Pixels (robosuite): {'; '.join(parts)}, rendered by robosuite as recorded; outages hide {hides}; "
            "methods train with a mask per sensor. ")


def prepare(cfgs: list[EvalDropoutConfig]) -> list[tuple[EvalDropoutConfig, bool, list[str]]]:
    """A pipeline's first step, where the jobs run (``run_on_worker``): for each config, itself checked, whether
    its MetaWorld dataset is still to collect (an existing one is checked against the run, once for configs that
    ask the same of it), and the runs its work folder holds finished (``finished_training``)."""
    seen: dict[tuple, int] = {}  # what a config asks of its dataset -> the demos per task the run records
    return [_prepare(c, seen) for c in cfgs]


def _prepare(cfg: EvalDropoutConfig, seen: dict[tuple, int]) -> tuple[EvalDropoutConfig, bool, list[str]]:
    checked(cfg)
    missing = False
    if any(t is None for _, t in train_jobs(cfg)):
        root, exists = dataset_location(cfg)
        missing = not exists
        asks = (cfg.dataset_repo_id, str(root), tuple(cfg.metaworld_tasks), tuple(cfg.cameras), cfg.image_size,
                cfg.state, cfg.expert_aim, cfg.demo_episodes, cfg._demo_episodes_given)
        if not missing:  # an existing dataset, checked against what the run asks once for every config asking it
            if asks not in seen:
                ensure_dataset(cfg)
                seen[asks] = cfg.demo_episodes
            cfg.demo_episodes = seen[asks]
    return cfg, missing, finished_training(cfg)


def jobs_machine(cfg: EvalDropoutConfig) -> tuple[dict, str]:
    """The machine and the device the jobs ran on (``membot.machine.machine``, ``resolve_device``), read where
    they run (``run_on_worker``)."""
    from membot.machine import machine

    return machine(), resolve_device(cfg.device)


def run_eval_dropout(cfg: EvalDropoutConfig, command: str | None = None) -> Path:
    """The whole pipeline; ``command`` is the command line recorded in the outputs. Under Ray this process reads
    and writes the work folder's logs and the outputs; whatever needs torch, LeRobot or MetaWorld runs on workers."""
    command = command or f"membot eval-dropout --preset={cfg.preset} --protocol={cfg.protocol}"
    start = time.perf_counter()
    pool = (cfg.backend, cfg.workers, cfg.ray_address)
    with backend_session(*pool):  # one Ray start for the whole run
        [(cfg, missing, reused)] = run_on_worker(*pool, prepare, [cfg])
        if missing:
            collect_missing(cfg)
        cells_before = reused_cells(cfg)
        records = train_and_evaluate(cfg)
        machine, device = run_on_worker(*pool, jobs_machine, cfg)
    # wall time of this invocation; a run that reused checkpoints or cells says so, since its time covers less
    timing = {"wall_time_s": round(time.perf_counter() - start, 1), "reused_checkpoints": reused,
              "reused_cells": cells_before, "backend": cfg.backend, "workers": cfg.workers, "device": device}
    return write_outputs(cfg, records, machine, command, timing)
