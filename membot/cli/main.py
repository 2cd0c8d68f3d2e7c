"""``membot <group> <source> [--key=value ...] [--config_path=FILE]``, LeRobot-style options.

Examples::

    membot collect metaworld --tasks='[reach-v3,push-v3]' --episodes=5 --overwrite=true
    membot collect metaworld --config_path=dataset_specs/metaworld_standard.yaml
    membot info --repo_id=local/metaworld_standard
    membot record robosuite --env_name=Lift --episodes=50 --output=outputs/robomimic/lift.hdf5
    membot convert robomimic outputs/robomimic/lift.hdf5 --repo_id=local/robomimic_lift
    membot combine --sources='{metaworld: local/metaworld_standard, lift: local/robomimic_lift}' --repo_id=local/mixed
    membot train --config_path=train.yaml --steps=2000
    membot eval-dropout --preset=small
    membot finetune --policy.path=CKPT --env.task=push-v3 --env.dropout.p=0.5 --demo_repo_id=local/metaworld_standard
    membot eval-dropout --preset=cpu --methods='[membot_lstm_full,memoryless]' --tasks='[push-v3]'
    membot tune-dropout --candidates='[base,long]' --test_episodes=25
    membot trace --preset=small --methods='[memoryless]' --tasks='[reach-v3]' --obs_probs='[0.5,1.0]' --episodes=2
"""

from __future__ import annotations

import gc
import logging
import os
import sys
import warnings
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import draccus
import draccus.argparsing
import draccus.utils

from membot.paths import default_repo_id

# where the sweep's and the tuning's jobs live, and what they import (torch, LeRobot, MetaWorld): Ray workers import
# these first (the sweep's module itself imports none of that, so that a Ray driver does not either)
JOBS_MODULES = ("membot.evaluation.sweep", "membot.evaluation.rollout")


@dataclass
class InfoConfig:
    """``membot info``: summarize a local dataset."""

    repo_id: str | None = None  # None: local/<the root's folder name> with --root, else the default dataset's
    root: str | None = None  # None = $HF_LEROBOT_HOME/<repo_id>


def _collect_metaworld(args: list[str]) -> None:
    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
    from membot.data.summary import describe_dataset

    cfg = _parse(CollectMetaWorldConfig, args)
    if cfg.push:
        from membot.hub import check_push_ready

        check_push_ready(cfg.repo_id)  # before collecting: a bad token should not cost a collection
    root = collect_metaworld(cfg)
    print(describe_dataset(cfg.repo_id, root))
    if cfg.push:
        from membot.hub import push_dataset

        push_dataset(root, cfg.repo_id, private=cfg.private)
        print(f"pushed dataset {cfg.repo_id} (private={cfg.private}); load it with LeRobotDataset({cfg.repo_id!r})")


@dataclass
class PushConfig:
    """``membot push dataset|policy``: upload a local dataset root or a ``pretrained_model`` folder."""

    repo_id: str = ""  # user/name on the Hub
    path: str | None = None  # dataset root (default $HF_LEROBOT_HOME/<local_repo_id>) or checkpoint folder
    local_repo_id: str | None = None  # dataset only: the local repo id whose root to push
    private: bool = False
    dataset_repo_id: str | None = None  # policy only: the training data, named in the model card


def _push(kind: str):
    def run(args: list[str]) -> None:
        from membot import hub
        from membot.data.writing import default_root

        cfg = _parse(PushConfig, args)
        if not cfg.repo_id:
            raise ValueError("--repo_id=user/name is required")
        if kind == "dataset":
            root = cfg.path or (default_root(cfg.local_repo_id) if cfg.local_repo_id else None)
            if root is None:
                raise ValueError("name the dataset with --path=ROOT or --local_repo_id=ID")
            hub.push_dataset(root, cfg.repo_id, private=cfg.private)
        else:
            if cfg.path is None:
                raise ValueError("--path=CHECKPOINT (a pretrained_model folder) is required")
            hub.push_policy(cfg.path, cfg.repo_id, private=cfg.private, dataset_repo_id=cfg.dataset_repo_id)
        print(f"pushed {kind} {cfg.repo_id} (private={cfg.private})")

    return run


def _with_file(args: list[str]) -> list[str]:
    """``membot convert robomimic FILE ...``: a leading positional argument is ``--file``."""
    return [f"--file={args[0]}", *args[1:]] if args and not args[0].startswith("-") else args


def _convert_robomimic(args: list[str]) -> None:
    from membot.data.robomimic import ConvertRobomimicConfig, convert_robomimic
    from membot.data.summary import describe_dataset

    cfg = _parse(ConvertRobomimicConfig, _with_file(args))
    if not cfg.file:
        raise ValueError("name the robomimic file: membot convert robomimic FILE.hdf5 [--repo_id=...]")
    if cfg.push:
        from membot.hub import check_push_ready

        check_push_ready(cfg.repo_id or "")
    root = convert_robomimic(cfg)
    repo_id = cfg.repo_id or f"local/{root.name}"
    print(describe_dataset(repo_id, root))
    if cfg.push:
        from membot.hub import push_dataset

        push_dataset(root, cfg.repo_id, private=cfg.private)
        print(f"pushed dataset {cfg.repo_id} (private={cfg.private})")


def _record_robosuite(args: list[str]) -> None:
    from membot.data.robomimic import RecordRobomimicConfig, record_robomimic

    stats = record_robomimic(_parse(RecordRobomimicConfig, args))
    print(f"{stats['env_name']}: expert success {stats['successes']}/{stats['episodes']} "
          f"({stats['success_rate']:.2f}), {stats['demos_written']} demos -> {stats['file']}")


def _download_robomimic(args: list[str]) -> None:
    from membot.data.robomimic import DownloadRobomimicConfig, download_robomimic

    print(download_robomimic(_parse(DownloadRobomimicConfig, args)))


# earlier spellings of `membot finetune` flags, accepted for one release with a warning (the config itself takes
# --env.obs_prob, --env.dropout_mode, --env.mean_outage and --env.obs_prob_max the same way)
FINETUNE_FLAG_ALIASES = {"--obs-prob": "--env.dropout.p", "--obs_prob": "--env.dropout.p"}


def _renamed(args: list[str], aliases: dict[str, str]) -> list[str]:
    out = []
    for arg in args:
        flag, sep, value = arg.partition("=")
        if flag in aliases:
            warnings.warn(f"{flag} is deprecated: use {aliases[flag]}", FutureWarning, stacklevel=2)
            arg = f"{aliases[flag]}{sep}{value}"
        out.append(arg)
    return out


def _combine(args: list[str]) -> None:
    from membot.data.combine import CombineConfig, combine
    from membot.data.summary import describe_dataset

    cfg = _parse(CombineConfig, args)
    root = combine(cfg)
    print(describe_dataset(cfg.repo_id, root))
    print(f"sources: {root / 'meta' / 'sources.json'} (train on it with --dataset.repo_id={cfg.repo_id})")


def _finetune(args: list[str]) -> None:
    from membot.finetune import FinetuneConfig, finetune

    out = finetune(_parse(FinetuneConfig, _renamed(args, FINETUNE_FLAG_ALIASES)))
    print(f"finetuned checkpoint: {out} (load it with --policy.path={out})")


def _train(args: list[str]) -> None:
    from membot.training.train import main as train_main

    out = train_main(args)
    if int(os.environ.get("RANK", "0")) == 0:  # under accelerate launch / torchrun, the main process says it once
        print(f"checkpoint: {out} (load it with --policy.path={out})")


def _info(args: list[str]) -> None:
    from membot.data.summary import describe_dataset
    from membot.data.writing import default_root

    cfg = _parse(InfoConfig, args)
    repo_id = cfg.repo_id or (f"local/{Path(cfg.root).name}" if cfg.root else default_repo_id())
    print(describe_dataset(repo_id, cfg.root or default_root(repo_id)))


def _ray_options(args: list[str]) -> tuple[int, str | None] | None:
    """(workers, ray_address) when the command line itself asks for the Ray backend, else None: also None for
    ``--help`` and with ``--config_path``, whose file may set the backend or the workers. Read by hand, since the
    config class that draccus parses into is what takes seconds to import."""
    from membot.parallel import DEFAULT_WORKERS

    options: dict[str, str | None] = {}
    for i, arg in enumerate(args):  # --key=value or --key value, as draccus reads them
        if arg.startswith("--"):
            key, eq, value = arg[2:].partition("=")
            following = args[i + 1] if i + 1 < len(args) else "-"
            options[key] = value if eq else (None if following.startswith("-") else following)
    if options.get("backend") != "ray" or "config_path" in options or "help" in options or "-h" in args:
        return None
    try:
        workers = int(options.get("workers") or DEFAULT_WORKERS)
    except ValueError:
        return None  # the config's own parsing reports it
    address = options.get("ray_address")
    return max(workers, 1), None if address in (None, "", "null", "None", "~") else address


def _early_backend(args: list[str]) -> AbstractContextManager:
    """With ``--backend=ray`` on the command line, Ray starts before the imports that parsing the config needs
    (torch, LeRobot: seconds) and its workers import the jobs' module meanwhile, so the two overlap; the pipeline
    then reuses that instance. Nothing for the process pool."""
    ray_options = _ray_options(args)
    if ray_options is None:
        return nullcontext()
    from membot.parallel import backend_session

    return backend_session("ray", *ray_options, warm=JOBS_MODULES)


def _eval_dropout(args: list[str]) -> None:
    with _early_backend(args):
        from membot.evaluation.sweep import EvalDropoutConfig, run_eval_dropout

        cfg = _parse(EvalDropoutConfig, args)
        out = run_eval_dropout(cfg, command=" ".join(["membot eval-dropout", *args]))
    print()
    intervals = (out / "table_intervals.md").read_text()
    print(intervals[intervals.index("Success (%)"):].strip() + "\n")  # the tables, without the header
    print(f"eval-dropout results: {out}")
    for name in ("table_absolute.md", "table_intervals.md", "comparison_paper.md", "fig_success_iid.png",
                 "fig_success_burst.png"):
        if (out / name).is_file():
            print(f"  {out / name}")


def _tune_dropout(args: list[str]) -> None:
    with _early_backend(args):
        from membot.evaluation.tuning import TuneDropoutConfig, tune_dropout

        cfg = _parse(TuneDropoutConfig, args)
        out = tune_dropout(cfg, command=" ".join(["membot tune-dropout", *args]))
    print((out / "targets.md").read_text())
    print(f"tune-dropout results: {out} (selection.md: the validation scores and the choice)")


def _eval_offline(args: list[str]) -> None:
    from membot.evaluation.offline import EvalOfflineConfig, run_eval_offline

    out = run_eval_offline(_parse(EvalOfflineConfig, args), command=" ".join(["membot eval-offline", *args]))
    summary = (out / "summary.md").read_text()
    print("\n" + summary[summary.index("**every step**"):summary.index("Checkpoints:")].strip() + "\n")
    print(f"eval-offline results: {out} (summary.md, summary.json, episodes.csv, fig_action_error.png)")


def _trace(args: list[str]) -> None:
    from membot.evaluation.trace import TraceConfig, trace

    out = trace(_parse(TraceConfig, args))
    print(f"trace: every step of the cells' episodes in {out}")


COMMANDS: dict[tuple[str, ...], tuple[Callable[[list[str]], None], str]] = {
    ("collect", "metaworld"): (_collect_metaworld, "scripted MetaWorld experts -> LeRobot dataset"),
    ("convert", "robomimic"): (_convert_robomimic, "robomimic HDF5 file -> LeRobot dataset"),
    ("record", "robosuite"): (_record_robosuite, "scripted Lift / PickPlaceCan experts -> robomimic HDF5 file"),
    ("download", "robomimic"): (_download_robomimic, "a robomimic v1.5 file from the Hub (amandlek/robomimic)"),
    ("combine",): (_combine, "several LeRobot datasets (one per source) -> one, padded, for multi-source training"),
    ("finetune",): (_finetune, "online recurrent SAC finetuning of a membot checkpoint under dropout"),
    ("train",): (_train, "lerobot-train's config and checkpoints for membot, fed by in-memory windows (fast)"),
    ("info",): (_info, "summarize a local LeRobot dataset"),
    ("push", "dataset"): (_push("dataset"), "push a local LeRobot dataset to the Hub"),
    ("push", "policy"): (_push("policy"), "push a membot checkpoint (pretrained_model folder) to the Hub"),
    ("eval-dropout",): (_eval_dropout, "success and return vs observation probability p (trains what is missing)"),
    ("eval-offline",): (_eval_offline, "action error vs p on a dataset's recorded episodes (no simulator needed)"),
    ("tune-dropout",): (_tune_dropout, "choose each method's training settings on the validation split, report test"),
    ("trace",): (_trace, "every step of a sweep's episodes (eval-dropout's options; trains nothing) -> CSV"),
}


def _text_fields(cls) -> set[str]:
    """Top-level fields typed ``str`` (or ``str | None``)."""
    import dataclasses
    import typing

    if not dataclasses.is_dataclass(cls):
        return set()
    hints = typing.get_type_hints(cls)
    return {f.name for f in dataclasses.fields(cls) if hints.get(f.name) in (str, str | None)}


def _parse(cls, args: list[str]):
    import json

    config_path = None
    rest = []
    text = _text_fields(cls)
    for arg in args:
        if arg.startswith("--config_path="):
            config_path = arg.split("=", 1)[1]
            continue
        name, eq, value = arg[2:].partition("=")
        if (arg.startswith("--") and eq and name in text and value and value[0] not in "'\""
                and value not in ("null", "~", "None")):
            arg = f"--{name}={json.dumps(value)}"  # draccus reads values as YAML: a note with ": " is text, not a map
        rest.append(arg)
    parser = draccus.argparsing.ArgumentParser(cls, config_path=config_path)
    for action in parser.parser._actions:  # help comes from the configs' comments; argparse reads "%" as a format
        if action.help:
            action.help = action.help.replace("%", "%%")
    try:
        return parser.parse_args(rest)
    except draccus.utils.ParsingError as e:
        # draccus hides the config's own message (bad task name, p outside [0, 1], ...) behind its cause
        cause = e.__cause__
        while isinstance(cause, draccus.utils.ParsingError | draccus.utils.DecodingError) and cause.__cause__:
            cause = cause.__cause__
        raise ValueError(str(cause) if cause else str(e)) from e


def _user_errors() -> tuple[type[Exception], ...]:
    """The errors that mean bad input, printed as one line. A ``HubError`` can only come once ``membot.hub`` is
    imported, which the commands do when they need it: importing it here would load LeRobot for every command."""
    hub = sys.modules.get("membot.hub")
    return (ValueError, FileExistsError, FileNotFoundError) + ((hub.HubError,) if hub else ())


# libraries that log at INFO what no user acts on (PyOpenGL: "No OpenGL_accelerate module loaded", on every command
# that imports MetaWorld; matplotlib: its font cache being built)
QUIET_LOGGERS = ("OpenGL", "matplotlib")


def _usage() -> str:
    rows = "\n".join(f"  membot {' '.join(k):<20} {doc}" for k, (_, doc) in COMMANDS.items())
    return f"usage: membot <command> [--key=value ...] [--config_path=FILE]\n\ncommands:\n{rows}\n"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"  # offscreen rendering (cameras) on a headless machine; read at MuJoCo's import
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    for name in QUIET_LOGGERS:  # LeRobot reports on the root logger at INFO; these libraries' INFO lines are noise
        logging.getLogger(name).setLevel(logging.WARNING)
    for n in (2, 1):
        key = tuple(argv[:n])
        if key in COMMANDS:
            try:
                COMMANDS[key][0](argv[n:])
            except _user_errors() as e:
                sys.stderr.write(f"membot {' '.join(key)}: error: {e}\n")
                return 2
            return 0
    sys.stderr.write(_usage())
    return 0 if argv[:1] in (["-h"], ["--help"]) else 2


def console() -> int:
    """The ``membot`` executable: ``main``, then the interpreter's exit without its last garbage collections. Those
    walk every object that torch and LeRobot made (about 1 s of `membot info` on 2 cores); frozen, they are skipped.
    Nothing is lost by it: a command closes what it writes before it returns."""
    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":
    raise SystemExit(console())
