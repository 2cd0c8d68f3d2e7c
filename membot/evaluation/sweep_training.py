"""The sweep's training: which runs a config needs (one per method on the MetaWorld dataset, one per method and
robosuite dataset), where each lives, and running the missing ones through ``membot train`` on the job pool with
one progress bar of summed steps. Runs that differ only in settings no training reads are trained once and copied
(``plan_training``)."""

from __future__ import annotations

import logging
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from membot.evaluation.methods import BOUNDED_LIKELIHOOD, EXPERT, get_method
from membot.evaluation.sweep_config import EvalDropoutConfig, checked, resolve_device
from membot.parallel import JobRunner, counted_bar, job_runner, run_on_worker
from membot.paths import last_model
from membot.protocols import TRAIN_SEED

log = logging.getLogger(__name__)
Run = tuple[EvalDropoutConfig, tuple[str, str | None]]  # a config and one of its training jobs (method, task)
Copy = tuple[EvalDropoutConfig, tuple[str, str | None], Path]  # a run made from another's checkpoints, and its folder


def run_dir(cfg: EvalDropoutConfig, method: str, task: str | None = None) -> Path:
    """Where a method is trained: one multi-task run on the MetaWorld dataset, one run per robosuite dataset (the
    default training seed's directly under ``checkpoints/``, another seed's under ``checkpoints/train_seed_<k>/``)."""
    root = Path(cfg.work_dir) / "checkpoints"
    if cfg.train_seed != TRAIN_SEED:
        root = root / f"train_seed_{cfg.train_seed}"
    if task in cfg.robomimic:
        return root / "robomimic" / task / method
    return root / method


def checkpoint_dir(cfg: EvalDropoutConfig, method: str, task: str | None = None) -> Path:
    """The ``pretrained_model`` a method acts with on ``task`` (the MetaWorld checkpoint when ``task`` is None)."""
    for key in ((run_name(method, task),) if task in cfg.robomimic else ()) + (method,):
        if key in cfg.checkpoints:
            return Path(cfg.checkpoints[key])
    return last_model(run_dir(cfg, method, task))


def train_jobs(cfg: EvalDropoutConfig) -> list[tuple[str, str | None]]:
    """(method, robosuite task or None for the MetaWorld run) of every checkpoint this config trains."""
    jobs = []
    for m in cfg.methods:
        if m == EXPERT:
            continue
        if m in cfg.checkpoints:
            continue
        if cfg.metaworld_tasks:
            jobs.append((m, None))
        jobs += [(m, t) for t in cfg.robomimic if t in cfg.tasks and run_name(m, t) not in cfg.checkpoints]
    return jobs


def _pretrain_config(cfg: EvalDropoutConfig, method: str, task: str | None) -> Any:
    """The ``PretrainConfig`` that trains ``method`` (on the robosuite ``task``, or on the MetaWorld dataset)."""
    from lerobot_policy_membot import MembotConfig

    from membot.training.pretrain import PretrainConfig

    robomimic = task in cfg.robomimic
    # robomimic grippers sit exactly at +-1: its datasets train with the likelihood that stays bounded there
    bounds = BOUNDED_LIKELIHOOD if robomimic else {}
    policy = MembotConfig(**{**bounds, **get_method(method).policy_settings(cfg.policy_overrides),
                             "optimizer_lr": cfg.lr, "device": resolve_device(cfg.device)})
    if cfg.cameras:  # the state and each camera drop on their own masks
        policy.sensor_masks = True
    if robomimic and policy.history == "full":
        policy.full_history_steps = _robomimic_window(cfg.robomimic[task])
    if robomimic:
        from membot.envs.robosuite import dataset_cameras, group_dims, read_robomimic_meta

        if dataset_cameras(cfg.robomimic[task])[0]:  # a pixel dataset: the state and each camera drop on their own
            policy.sensor_masks = True
        dims = group_dims(read_robomimic_meta(cfg.robomimic[task]), cfg.robosuite_dropout)
        if dims is not None:
            policy.mask_dims = dims
    full = policy.history == "full" and policy.observer != "none"
    steps = cfg.train_steps
    repo_id, root = ((f"local/{Path(cfg.robomimic[task]).name}", cfg.robomimic[task]) if robomimic
                     else (cfg.dataset_repo_id, cfg.dataset_root))
    return PretrainConfig(
        repo_id=repo_id, root=root, output_dir=str(run_dir(cfg, method, task)),
        policy=policy, steps=steps, seed=cfg.train_seed,
        batch_size=cfg._full_history_batch_size() if full else cfg.batch_size,
        save_freq=max(1, steps // 4), log_freq=max(1, steps // 20), progress=False)


def train_one(args: tuple[EvalDropoutConfig, tuple[str, str | None], int, Any]) -> str:
    import functools

    import torch

    from membot.training.pretrain import pretrain

    cfg, (method, task), slot, steps_seen = args
    torch.set_num_threads(1)
    train = _pretrain_config(cfg, method, task)
    on_step = None if steps_seen is None else functools.partial(steps_seen.set, slot)
    return str(pretrain(train, resume=True, on_step=on_step))


def _robomimic_window(root: str) -> int:
    """Full-history windows of a robomimic dataset: its longest demo."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(f"local/{Path(root).name}", root=root)
    return int(max(meta.episodes["length"]))


def ensure_checkpoints(cfg: EvalDropoutConfig) -> None:
    """Train every checkpoint of this config that its work folder lacks (resuming cut runs)."""
    train_runs([(cfg, job) for job in train_jobs(cfg)], cfg.backend, cfg.workers, cfg.ray_address, cfg.progress)


def train_runs(runs: list[tuple[EvalDropoutConfig, tuple[str, str | None]]], backend: str, workers: int,
               ray_address: str | None = None, progress: bool = True) -> list[str]:
    """Train the unfinished ones of ``runs`` ((config, (method, robosuite task or None))) together on one pool, so
    runs of different configs (settings, training seeds) share the workers. A run that would train the same weights
    as another (settings differing only in how the policy acts, e.g. ``action_selection``) is not trained again: the
    other's checkpoints are copied to it (``copy_run``). Returns the run folders made by copying. The plan and the
    copies run where the jobs do (``run_on_worker``)."""
    todo, copies = run_on_worker(backend, workers, ray_address, plan_training, runs)
    if todo:
        _train_on_pool(todo, backend, workers, ray_address, progress)
    if copies:
        run_on_worker(backend, workers, ray_address, copy_runs, copies)
    return [str(run_dir(c, *job)) for c, job, _ in copies]


def copy_runs(copies: list[Copy]) -> None:
    from membot.training.pretrain import copy_run

    for c, job, source in copies:
        copy_run(source, _pretrain_config(c, *job))


def plan_training(runs: list[Run]) -> tuple[list[Run], list[Copy]]:
    """The unfinished ones of ``runs``, split into those to train, in the order to start them, and those to copy
    from a run with the same training key, or from a longer run of the same settings that saves a checkpoint at
    their steps (``copy_run``): (config, job, the folder it copies). It builds every run's ``PretrainConfig`` and
    reads the work folders, so under Ray it runs on a worker (``run_on_worker``)."""
    from membot.training.pretrain import saved_steps, training_key

    unique = {run_dir(checked(c), *job): (c, job) for c, job in runs}
    keyed = []
    for folder, (c, job) in unique.items():
        train = _pretrain_config(c, *job)
        keyed.append((folder, c, job, train, training_key(train), training_key(train, length=False),
                      _training_finished(c, *job)))
    # training key -> the folder of a finished run with those weights, or of the run that will train them here;
    # key less the length -> (the steps it saves a checkpoint at, its folder) of each such run
    sources = {key: folder for folder, _, _, _, key, _, finished in keyed if finished}
    longer: dict[str, list[tuple[set[int], Path]]] = {}
    for folder, _, _, _, _, prefix, finished in keyed:
        if finished:
            longer.setdefault(prefix, []).append((set(saved_steps(folder)), folder))
    train_here, copies = set(), []
    # the longest first: a shorter run of the same settings then finds the one whose checkpoint it is
    for folder, _, _, train, key, prefix, finished in sorted(keyed, key=lambda k: -k[3].steps):
        if finished:
            continue
        saves = [f for steps, f in longer.get(prefix, []) if train.steps in steps]
        if key in sources:
            copies.append((*unique[folder], sources[key]))
        elif saves:
            copies.append((*unique[folder], saves[0]))
        else:
            sources[key] = folder
            longer.setdefault(prefix, []).append((_saves_at(train), folder))
            train_here.add(folder)
    todo = [(c, job) for folder, c, job, *_ in keyed if folder in train_here]
    # recurrent full-history methods cost the most: start them first so the pool ends together
    todo.sort(key=lambda run: get_method(run[1][0]).policy.get("history") != "full"
              or get_method(run[1][0]).policy["observer"] in ("none", "framestack"))
    return todo, copies


def _saves_at(train: Any) -> set[int]:
    """The steps a ``PretrainConfig``'s run will save a checkpoint at, by LeRobot's rule as ``membot train`` uses it."""
    from lerobot.common.train_utils import should_save_checkpoint

    return {step for step in range(1, train.steps + 1) if should_save_checkpoint(step, train.save_freq, train.steps)}


def pretrain_bar(runner: JobRunner, todo: list[Run], progress: bool) -> AbstractContextManager[Any]:
    """The training steps of ``todo``'s jobs as one bar (``counted_bar``); yields the counts the jobs report into."""
    return counted_bar(runner, sum(c.train_steps for c, _ in todo), f"pretrain {len(todo)} runs", "step", progress)


def log_pretraining(todo: list[Run], backend: str) -> None:
    log.info("pretraining %s (%s backend)",
             [f"{m} ({c.train_steps} steps, seed {c.train_seed})" for c, (m, _) in todo], backend)


def _train_on_pool(todo: list[Run], backend: str, workers: int, ray_address: str | None, progress: bool) -> None:
    log_pretraining(todo, backend)
    with (job_runner(backend, workers, ray_address, slots=len(todo) if progress else 0) as runner,
          pretrain_bar(runner, todo, progress) as counts):
        for _ in runner.map(train_one, [(c, job, i, counts) for i, (c, job) in enumerate(todo)]):
            pass


def finished_training(cfg: EvalDropoutConfig) -> list[str]:
    """The runs of this config that the work folder already holds at ``train_steps`` (``method``, or
    ``method@task`` for a robosuite task): what a resumed invocation's wall time does not cover."""
    checked(cfg)
    return [run_name(m, t) for m, t in train_jobs(cfg) if _training_finished(cfg, m, t)]


def run_name(method: str, task: str | None = None) -> str:
    """A training run's name: ``method`` for the MetaWorld run, ``method@task`` for a robosuite task's (the
    ``checkpoints`` key that names it)."""
    return method if task is None else f"{method}@{task}"


def _training_finished(cfg: EvalDropoutConfig, method: str, task: str | None = None) -> bool:
    """Whether the work folder holds this method's run at ``train_steps``; a run there with other settings, or
    trained further, is an error rather than a result to reuse."""
    from membot.training.pretrain import check_same_run
    from membot.training.train import last_step

    reached = last_step(run_dir(cfg, method, task))
    if reached:
        check_same_run(_pretrain_config(cfg, method, task))
    return reached >= cfg.train_steps
