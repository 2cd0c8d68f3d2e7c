"""Dropout measured on recorded episodes, without a simulator: how far a policy's actions fall from a dataset's
when frames go missing (``membot eval-offline``).

A real robot's dataset has no simulator to roll out in, so ``eval-dropout``'s success rate cannot be had. What can
be had is the question a belief answers: given the frames that arrived, what action comes next? Each checkpoint acts
step by step (``act``, one belief per episode, as on the robot) along each recorded episode, the frames its mask drops
zeroed, and its action is compared with the recorded one. The error is open-loop: the recorded states go on whatever
the policy does, so a small error is necessary for acting well under dropout, not proof of it.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from membot.dropout import DropoutConfig, episode_rng, group_rng, sample_mask

DROPOUT_GROUPS = ("all", "cameras", "object")
COLUMNS = ("checkpoint", "p", "episode", "task", "steps", "dropped", "nmse", "nmse_dropped", "nmse_observed", "mse")


@dataclass
class EvalOfflineConfig:
    """``membot eval-offline``: action error against p on a LeRobot dataset's episodes, one row per checkpoint."""

    # name -> pretrained_model folder or Hub repo id, e.g. {membot: outputs/a/..., memoryless: outputs/b/...}
    checkpoints: dict[str, str] = field(default_factory=dict)
    dataset_repo_id: str = ""  # the LeRobot dataset whose episodes are replayed (a local one, or the Hub's)
    dataset_root: str | None = None  # default $HF_LEROBOT_HOME/<dataset_repo_id>
    # the episodes to replay (held out from training, so the error is not memorised); None: every episode
    episodes: list[int] | None = None
    # the probabilities p that a frame arrives (eval-dropout's name for its iid grid)
    obs_probs: list[float] = field(default_factory=lambda: [0.25, 0.5, 0.75, 1.0])
    mode: str = "iid"  # iid | burst (Gilbert-Elliott outages of mean length mean_outage frames)
    mean_outage: float = 5.0  # L, frames (burst mode only)
    # what an outage hides: all (the whole frame, state and cameras together) | cameras (each camera on its own mask,
    # the state always seen: eval-dropout's --camera_dropout=cameras) | object (robomimic's object state, from a
    # dataset `membot convert robomimic` wrote: eval-dropout's --robosuite_dropout=object)
    dropout_group: str = "all"
    # with group all: only these entries of observation.state drop (one flaky sensor of your robot's state), the rest
    # of the state, the environment state and the cameras always seen; None: the whole frame
    dropout_dims: list[int] | None = None
    # an episode's mask is a function of (mask_seed, episode index) alone: every checkpoint meets the same outages
    mask_seed: int = 0
    output_dir: str = "outputs/eval_offline"  # episodes.csv, summary.md/json, fig_action_error.png
    device: str | None = None  # where the checkpoints act: None picks CUDA when present, else the CPU; or name one
    progress: bool = True  # a bar of the replayed steps

    def __post_init__(self) -> None:
        if not self.checkpoints:
            raise ValueError("checkpoints is empty: name at least one, e.g. --checkpoints='{membot: DIR}'")
        if not self.dataset_repo_id:
            raise ValueError("dataset_repo_id is empty: name the LeRobot dataset whose episodes to replay")
        if not self.obs_probs:
            raise ValueError("obs_probs is empty: name at least one observation probability")
        for p in self.obs_probs:
            DropoutConfig(mode=self.mode, p=p, mean_outage=self.mean_outage)  # p in [0, 1], mode and L checked
        if self.dropout_group not in DROPOUT_GROUPS:
            raise ValueError(f"dropout_group={self.dropout_group!r} must be one of {DROPOUT_GROUPS}")
        if self.dropout_dims is not None:
            if self.dropout_group != "all":
                raise ValueError(f"dropout_dims names the state entries that drop; it goes with dropout_group='all', "
                                 f"not {self.dropout_group!r}")
            if not self.dropout_dims or min(self.dropout_dims) < 0 or len(set(self.dropout_dims)) < len(
                    self.dropout_dims):
                raise ValueError(f"dropout_dims={self.dropout_dims} must be distinct state indices >= 0, at least one")
        if self.episodes is not None and not self.episodes:
            raise ValueError("episodes is empty: leave it unset to replay every episode")


@dataclass
class Episodes:
    """The replayed episodes' states (N, T, D), actions (N, T, A), camera frames ({key: (N, T, H, W, 3) uint8}) and
    environment states (N, T, E) where a checkpoint takes them, zero-padded past each one's ``length``."""

    index: list[int]
    task: list[str]
    length: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    action_var: np.ndarray  # (A,) the dataset's action variance: what predicting the mean action scores per entry
    images: dict[str, np.ndarray] = field(default_factory=dict)
    camera_order: list[str] = field(default_factory=list)  # every camera of the dataset, in its features' order
    env_states: np.ndarray | None = None  # observation.environment_state: object poses some datasets record
    root: Path | None = None  # the dataset's folder


def read_episodes(cfg: EvalOfflineConfig, cameras: tuple[str, ...] = (), env_state: bool = False) -> Episodes:
    """The chosen episodes of the dataset, held in memory: states and actions by one column read each, the
    ``cameras`` image features the checkpoints take (video features decoded frame by frame by LeRobot), and with
    ``env_state`` the environment state."""
    from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

    from membot.hub import open_dataset

    dataset = open_dataset(cfg.dataset_repo_id, cfg.dataset_root)
    for key in (OBS_STATE, ACTION, *cameras, *([OBS_ENV_STATE] if env_state else [])):
        if key not in dataset.features:
            raise ValueError(f"dataset {cfg.dataset_repo_id} has no {key!r} feature; it has {sorted(dataset.features)}")
    table = dataset.hf_dataset.with_format(None).with_format("numpy")
    episode_of = np.asarray(table["episode_index"], dtype=np.int64)
    states = np.asarray(table[OBS_STATE], dtype=np.float32)
    actions = np.asarray(table[ACTION], dtype=np.float32)
    task_index = np.asarray(table["task_index"], dtype=np.int64)
    tasks = dataset.meta.tasks
    name_of = {int(i): t for t, i in zip(tasks.index, tasks["task_index"], strict=True)}
    present = sorted(set(episode_of.tolist()))
    wanted = present if cfg.episodes is None else list(cfg.episodes)
    missing = sorted(set(wanted) - set(present))
    if missing:
        raise ValueError(f"dataset {cfg.dataset_repo_id} has no episode(s) {missing}; it holds {len(present)} "
                         f"(indices {present[0]}-{present[-1]})")
    rows = [np.flatnonzero(episode_of == e) for e in wanted]
    length = np.array([len(r) for r in rows])
    t = int(length.max())
    padded_s, padded_a = _padded(states, rows, t), _padded(actions, rows, t)
    padded_e = _padded(np.asarray(table[OBS_ENV_STATE], dtype=np.float32), rows, t) if env_state else None
    images = {key: _camera_frames(dataset, table, key, rows, t) for key in cameras}
    order = [k for k, f in dataset.features.items() if f["dtype"] in ("image", "video")]
    return Episodes(index=wanted, task=[name_of[int(task_index[r[0]])] for r in rows], length=length,
                    states=padded_s, actions=padded_a, action_var=actions.var(axis=0), images=images,
                    camera_order=order, env_states=padded_e, root=Path(dataset.root))


def _padded(column: np.ndarray, rows: list[np.ndarray], steps: int) -> np.ndarray:
    """One column's rows of each replayed episode as (N, T, width), zero past each episode's end."""
    out = np.zeros((len(rows), steps, column.shape[1]), dtype=np.float32)
    for i, r in enumerate(rows):
        out[i, :len(r)] = column[r]
    return out


def _camera_frames(dataset: Any, table: Any, key: str, rows: list[np.ndarray], steps: int) -> np.ndarray:
    """One camera's frames of the replayed episodes as (N, T, H, W, 3) uint8, as an env gives them."""
    if dataset.features[key]["dtype"] == "image":
        def frames(r: np.ndarray) -> np.ndarray:
            return np.stack([np.asarray(x) for x in table[r.tolist()][key]])
    else:  # a video: LeRobot decodes each frame (floats in [0, 1], channels first)
        def frames(r: np.ndarray) -> np.ndarray:
            return np.stack([(dataset[int(i)][key].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)
                             for i in r])
    first = frames(rows[0][:1])
    out = np.zeros((len(rows), steps, *first.shape[1:]), dtype=np.uint8)
    for i, r in enumerate(rows):
        out[i, :len(r)] = frames(r)
    return out


def check_fits(name: str, path: Path, policy: Any, episodes: Episodes, repo_id: str) -> None:
    """A checkpoint must take the dataset's state, environment state and camera frames, act in its action space, and
    know every replayed task."""
    from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

    cfg = policy.config
    for key in cfg.image_features:
        want, have = tuple(cfg.input_features[key].shape), episodes.images[key].shape[2:]
        if want != (have[2], have[0], have[1]):
            raise ValueError(f"checkpoint {name} ({path}) takes {key} of shape {want} (channels first); dataset "
                             f"{repo_id} has frames of {have} (height, width, channels)")
    state, action = cfg.input_features[OBS_STATE].shape[-1], cfg.output_features[ACTION].shape[-1]
    if (state, action) != (episodes.states.shape[-1], episodes.actions.shape[-1]):
        raise ValueError(f"checkpoint {name} ({path}) takes states of {state} and acts in {action} entries; dataset "
                         f"{repo_id} has states of {episodes.states.shape[-1]} and actions of "
                         f"{episodes.actions.shape[-1]}")
    if OBS_ENV_STATE in cfg.input_features:
        want, have = cfg.input_features[OBS_ENV_STATE].shape[-1], episodes.env_states.shape[-1]
        if want != have:
            raise ValueError(f"checkpoint {name} ({path}) takes {OBS_ENV_STATE} of {want} entries; dataset {repo_id} "
                             f"has {have}")
    known = getattr(cfg, "task_names", None)
    unknown = sorted(set(episodes.task) - set(known)) if known else []
    if unknown:
        raise ValueError(f"checkpoint {name} ({path}) has no head for task(s) {unknown} of dataset {repo_id}; it "
                         f"knows {known}")


def state_dims(cfg: EvalOfflineConfig, episodes: Episodes) -> list[int] | None:
    """The state entries an outage hides (None: the whole frame): ``dropout_dims``, or with group ``object`` the
    object key's entries of a converted robomimic dataset's layout, as eval-dropout's robosuite envs hide them."""
    dims = cfg.dropout_dims
    if cfg.dropout_group == "object":
        from membot.envs.robosuite import group_dims, read_robomimic_meta

        dims = group_dims(read_robomimic_meta(episodes.root), "object")
    width = episodes.states.shape[-1]
    if dims is not None and max(dims) >= width:
        raise ValueError(f"dropout_dims={dims} out of range: dataset {cfg.dataset_repo_id} has states of {width} "
                         "entries")
    return dims


def unaware_of_outage(policy_config: Any, dims: list[int] | None) -> bool:
    """Whether a MEMBOT checkpoint meets outages of ``dims`` it cannot read: it takes a frame as missing when its
    ``mask_dims`` (all of the state when empty) are zero, so other hidden entries' zeros reach it as readings."""
    mask_dims = getattr(policy_config, "mask_dims", None)
    return dims is not None and mask_dims is not None and sorted(mask_dims) != sorted(dims)


def draw_masks(drop: DropoutConfig, episodes: Episodes, seed: int, group: str = "all"
               ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(N, T) bits of the frame being whole, and with ``group='cameras'`` each replayed camera's own (N, T) bits,
    drawn as ``ObservationDropout`` draws an env's: the frame's (or the first camera's) from ``episode_rng(seed, e)``,
    camera g >= 1 of the dataset's order from ``group_rng(seed, e, g)``. In camera mode the frame is whole when every
    replayed camera is seen."""
    shape = episodes.states.shape[:2]

    def draw(g: int) -> np.ndarray:
        bits = np.zeros(shape, dtype=bool)
        for i, (e, n) in enumerate(zip(episodes.index, episodes.length, strict=True)):
            bits[i, :n] = sample_mask(drop, int(n), episode_rng(seed, e) if g == 0 else group_rng(seed, e, g))
        return bits

    if group in ("all", "object"):  # the frame's (or its state group's) one mask
        return draw(0), {}
    if not episodes.images:
        raise ValueError("dropout_group='cameras' drops each camera on its own mask: no checkpoint takes a camera")
    cameras = {key: draw(episodes.camera_order.index(key)) for key in episodes.images}
    return np.logical_and.reduce(list(cameras.values())), cameras


def replay(policy: Any, pre: Any, post: Any, episodes: Episodes, masks: np.ndarray, bar: Any = None,
           camera_masks: dict[str, np.ndarray] | None = None, state_dims: list[int] | None = None) -> np.ndarray:
    """The policy's actions (N, T, A) along every episode at once, one belief each, the frames whose mask is False
    zeroed, state, environment state and cameras together, as ``ObservationDropout`` zeroes an env's (an all-zero
    state is an outage to a MEMBOT policy, and what any other policy would be given). With ``camera_masks`` each camera
    is zeroed on its own and the states are always seen; with ``state_dims`` only those state entries are (a MEMBOT
    policy trained with them as its ``mask_dims`` reads the outage from them), and the rest is always seen."""
    from lerobot.utils.constants import OBS_ENV_STATE, OBS_IMAGES

    from membot.checkpoints import act

    cameras = {key.removeprefix(f"{OBS_IMAGES}."): key for key in policy.config.image_features}
    env_states = episodes.env_states if OBS_ENV_STATE in policy.config.input_features else None
    hides = np.ones(episodes.states.shape[-1], dtype=bool) if state_dims is None else np.isin(
        np.arange(episodes.states.shape[-1]), state_dims)  # the state entries an outage zeroes
    rest_seen = bool(camera_masks) or state_dims is not None  # the environment state and cameras never drop
    policy.reset()
    out = np.zeros_like(episodes.actions)
    for t in range(episodes.states.shape[1]):
        seen = masks[:, t]
        state = episodes.states[:, t] if camera_masks else np.where(seen[:, None] | ~hides, episodes.states[:, t], 0.0)
        frame: Any = state.astype(np.float32)
        if cameras or env_states is not None:  # an env's observation dict, converted as LeRobot converts env frames
            frame = {"agent_pos": frame}
        if env_states is not None:
            frame["environment_state"] = env_states[:, t] if rest_seen else np.where(
                seen[:, None], env_states[:, t], 0.0).astype(np.float32)
        if cameras:
            shown = {key: camera_masks[key][:, t, None, None, None] if camera_masks else
                     (masks[:, t] | rest_seen)[:, None, None, None] for key in cameras.values()}
            frame["pixels"] = {
                camera: np.where(shown[key], episodes.images[key][:, t], 0) for camera, key in cameras.items()}
        out[:, t] = act(policy, pre, post, frame, episodes.task)
        if bar is not None:
            bar.update(1)
    return out


def episode_errors(predicted: np.ndarray, episodes: Episodes, masks: np.ndarray) -> list[dict]:
    """Per episode: the squared action error summed over entries, over the dataset's total action variance (nmse: 1
    is as far off as always acting the mean action), on all its steps, its dropped ones and its observed ones."""
    squared = ((predicted - episodes.actions) ** 2).sum(axis=-1)
    total_var = max(float(episodes.action_var.sum()), 1e-12)
    rows = []
    for i, n in enumerate(episodes.length):
        err, seen = squared[i, :n], masks[i, :n]
        rows.append({"episode": episodes.index[i], "task": episodes.task[i], "steps": int(n),
                     "dropped": int((~seen).sum()), "nmse": _mean(err) / total_var,
                     "nmse_dropped": _mean(err[~seen]) / total_var, "nmse_observed": _mean(err[seen]) / total_var,
                     "mse": _mean(err) / predicted.shape[-1]})
    return rows


def _mean(x: np.ndarray) -> float:
    return float(x.mean()) if len(x) else math.nan


def summarize(rows: list[dict]) -> list[dict]:
    """Mean nmse over episodes per (checkpoint, p), with the std over episodes and a normal 95% interval of the mean."""
    import pandas as pd

    out = []
    for (name, p), g in pd.DataFrame(rows).groupby(["checkpoint", "p"], sort=False):
        entry = {"checkpoint": name, "p": float(p), "episodes": len(g)}
        for key in ("nmse", "nmse_dropped", "nmse_observed"):
            x = g[key].dropna().to_numpy()
            mean = float(x.mean()) if len(x) else math.nan
            std = float(x.std(ddof=1)) if len(x) > 1 else math.nan
            half = 1.96 * std / math.sqrt(len(x)) if len(x) > 1 else math.nan
            entry.update({key: mean, f"{key}_std": std, f"{key}_low": mean - half, f"{key}_high": mean + half})
        out.append(entry)
    return out


def render(summary: list[dict], meta: dict) -> str:
    ps = sorted({s["p"] for s in summary})
    names = list(dict.fromkeys(s["checkpoint"] for s in summary))
    cell = {(s["checkpoint"], s["p"]): s for s in summary}

    def text(s: dict, key: str) -> str:
        return "-" if math.isnan(s[key]) else f"{s[key]:.3f} [{s[f'{key}_low']:.3f}-{s[f'{key}_high']:.3f}]"

    lines = ["# Action error under dropout on recorded episodes (`membot eval-offline`)\n",
             f"Command: `{meta['command']}`. Dataset `{meta['dataset']}`, {meta['episodes']} episodes "
             f"({meta['steps']} steps); {meta['mode']} masks, seed {meta['mask_seed']}"
             f"{', each camera on its own (the state always seen)' if meta.get('dropout_group') == 'cameras' else ''}"
             f"{_dims_text(meta)}"
             " (episode e's mask depends on "
             f"(seed, e) alone: every checkpoint meets the same outages). Machine: {meta['machine']['cpu']}; wall time "
             f"{meta['wall_time_s']:.0f} s.\n",
             "Normalized action error (squared error over the dataset's action variance; 1 = always acting the mean "
             "action), mean over episodes [normal 95% interval]. Open-loop: the recorded states go on whatever the "
             "policy does.\n"]
    for key, title in (("nmse", "every step"), ("nmse_dropped", "dropped steps only (what memory has to carry)")):
        lines += [f"**{title}**\n", "| checkpoint | " + " | ".join(f"p = {p}" for p in ps) + " |",
                  "|---|" + "---|" * len(ps)]
        lines += [f"| {n} | " + " | ".join(text(cell[n, p], key) if (n, p) in cell else "-" for p in ps) + " |"
                  for n in names]
        lines.append("")
    lines += ["Checkpoints:"] + [f"- {n}: `{path}`" for n, path in meta["checkpoints"].items()]
    if meta.get("unaware_of_outage"):
        lines += ["", f"{', '.join(meta['unaware_of_outage'])}: MEMBOT checkpoints trained without "
                  f"`--policy.mask_dims={meta['dropout_dims']}`, so these outages are not flagged to them: they read "
                  "the hidden entries' zeros as readings."]
    return "\n".join(lines) + "\n"


def _dims_text(meta: dict) -> str:
    dims = meta.get("dropout_dims")
    if dims is None:
        return ""
    group = "the object state, " if meta.get("dropout_group") == "object" else ""
    shown = f"{dims[0]}-{dims[-1]}" if dims == list(range(dims[0], dims[-1] + 1)) else str(dims)
    return f", hiding {group}state entries {shown} only (the rest always seen)"


def plot(summary: list[dict], path: Path) -> None:
    """Action error against p per checkpoint, every step and dropped steps, with the 95% intervals as bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from membot.data.writing import savefig_atomic

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for ax, (key, title) in zip(axes, (("nmse", "every step"), ("nmse_dropped", "dropped steps")), strict=True):
        for name in dict.fromkeys(s["checkpoint"] for s in summary):
            rows = sorted((s for s in summary if s["checkpoint"] == name and not math.isnan(s[key])),
                          key=lambda s: s["p"])
            if not rows:
                continue
            ps = [s["p"] for s in rows]
            ax.plot(ps, [s[key] for s in rows], marker="o", label=name)
            ax.fill_between(ps, [s[f"{key}_low"] for s in rows], [s[f"{key}_high"] for s in rows], alpha=0.2)
        ax.set(title=title, xlabel="p (probability that a frame arrives)")
    axes[0].set_ylabel("action error (1 = the mean action)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    savefig_atomic(fig, path, dpi=110)
    plt.close(fig)


def run_eval_offline(cfg: EvalOfflineConfig, command: str = "membot eval-offline") -> Path:
    """Replay every checkpoint at every p; write episodes.csv, summary.json, summary.md and fig_action_error.png to
    ``output_dir`` (each atomically, after every replay is done: a failed run leaves no partial results)."""
    import pandas as pd
    from lerobot.utils.constants import OBS_ENV_STATE
    from tqdm.auto import tqdm

    from membot.checkpoints import load_pretrained, resolve_checkpoint
    from membot.data.writing import write_text_atomic
    from membot.evaluation.sweep_config import resolve_device
    from membot.machine import machine

    start = time.perf_counter()
    loaded, device = {}, resolve_device(cfg.device)
    for name, path in cfg.checkpoints.items():
        folder = resolve_checkpoint(path)
        loaded[name] = (folder, *load_pretrained(folder, device=device))
    cameras = tuple(dict.fromkeys(k for _, policy, _, _ in loaded.values() for k in policy.config.image_features))
    env_state = any(OBS_ENV_STATE in policy.config.input_features for _, policy, _, _ in loaded.values())
    episodes = read_episodes(cfg, cameras, env_state)
    for name, (folder, policy, _, _) in loaded.items():  # every checkpoint checked before any replay
        check_fits(name, folder, policy, episodes, cfg.dataset_repo_id)
    dims = state_dims(cfg, episodes)
    unaware = [name for name, (_, policy, _, _) in loaded.items() if unaware_of_outage(policy.config, dims)]
    if unaware:
        logging.warning("%s: MEMBOT checkpoints trained without --policy.mask_dims=%s read these outages' zeros as "
                        "readings", ", ".join(unaware), dims)
    masks = {p: draw_masks(DropoutConfig(mode=cfg.mode, p=p, mean_outage=cfg.mean_outage), episodes, cfg.mask_seed,
                           cfg.dropout_group) for p in cfg.obs_probs}
    rows = []
    steps = episodes.states.shape[1] * len(cfg.obs_probs) * len(loaded)
    with tqdm(total=steps, desc="eval-offline", unit="step", disable=not cfg.progress) as bar:
        for name, (_, policy, pre, post) in loaded.items():
            for p in cfg.obs_probs:
                whole, per_camera = masks[p]
                predicted = replay(policy, pre, post, episodes, whole, bar, per_camera or None, dims)
                rows += [{"checkpoint": name, "p": p, **r} for r in episode_errors(predicted, episodes, whole)]
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(rows)
    meta = {"command": command, "config": asdict(cfg), "dataset": cfg.dataset_repo_id,
            "episodes": len(episodes.index), "steps": int(episodes.length.sum()), "mode": cfg.mode,
            "dropout_group": cfg.dropout_group, "dropout_dims": dims, "unaware_of_outage": unaware,
            "mask_seed": cfg.mask_seed, "checkpoints": {n: str(v[0]) for n, v in loaded.items()}, "device": device,
            "machine": machine(), "wall_time_s": round(time.perf_counter() - start, 1)}
    write_text_atomic(out / "episodes.csv", pd.DataFrame(rows, columns=list(COLUMNS)).to_csv(index=False))
    write_text_atomic(out / "summary.json", json.dumps({**meta, "summary": summary}, indent=1) + "\n")
    write_text_atomic(out / "summary.md", render(summary, meta))
    plot(summary, out / "fig_action_error.png")
    return out
