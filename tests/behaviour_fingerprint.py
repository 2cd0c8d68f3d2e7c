"""A fingerprint of what the pipeline does: episode records and trained parameters of a small sweep and of short
MetaWorld and robosuite finetuning runs, from data collected here.

``tests/test_behaviour_unchanged.py`` recomputes it and compares it with ``tests/data/behaviour_reference.json``, so a
refactoring that changes what a sweep or a finetune run does fails the suite. Regenerate the reference only for a
change that is meant to alter behaviour, and say so in the commit (this drops every other CPU's reference)::

    .venv/bin/python tests/behaviour_fingerprint.py tests/data/behaviour_reference.json

Parameters are compared by SHA-256 of their bytes: CPU kernels give identical results for the same inputs, build,
thread count and CPU model, and the fingerprint runs on one thread. Another CPU (an AMD EPYC against an Intel Xeon)
takes other kernel paths and its parameters differ in the last bits, so the file keeps one reference per CPU model
and generation (an AMD EPYC of family 26 differs from the one of the first AMD reference, keyed by name alone).
Add this machine's from a commit whose behaviour equals the reference (the test passes there on a known CPU)::

    .venv/bin/python tests/behaviour_fingerprint.py --add tests/data/behaviour_reference.json
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import re
import sys
import tempfile
from pathlib import Path

# the recipe the references were written with, the observer's a_{t-1} input included (the policy's default since
# leaves it out)
SMALL = dict(encoder_dims=[32, 32], observer_dim=32, belief_dim=32, head_dims=[32], decoder_dims=[32],
             observer_input_prev_action=True)


def tensors_digest(tensors: dict) -> dict:
    """SHA-256 over every tensor (sorted by name) and the per-tensor sums, for reading a mismatch."""
    import torch

    h = hashlib.sha256()
    sums = {}
    for name in sorted(tensors):
        t = tensors[name].detach().contiguous().cpu()
        h.update(name.encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
        sums[name] = float(t.double().sum()) if t.is_floating_point() else int(t.sum())
    return {"sha256": h.hexdigest(), "sums": sums}


def checkpoint_digest(folder: Path) -> dict:
    from safetensors.torch import load_file

    return tensors_digest(load_file(Path(folder) / "model.safetensors"))


def log_rows(path: Path) -> list[dict]:
    """The finetune log without its wall-time column."""
    import pandas as pd

    frame = pd.read_csv(path).drop(columns=["seconds"])
    return json.loads(frame.to_json(orient="records", double_precision=15))


def fingerprint(work: Path) -> dict:
    import torch

    torch.set_num_threads(1)
    from lerobot_policy_membot import MembotConfig

    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld
    from membot.data.robomimic import ConvertRobomimicConfig, RecordRobomimicConfig, convert_robomimic, record_robomimic
    from membot.dropout import DropoutConfig
    from membot.evaluation.sweep import EvalDropoutConfig, checkpoint_dir, run_eval_dropout
    from membot.finetune import FinetuneConfig, FinetuneEnv, PolicySource, finetune
    from membot.training.pretrain import PretrainConfig, pretrain

    out: dict = {}
    root = collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3", "handle-press-v3"], episodes=4,
                                                    repo_id="local/fp", root=str(work / "ds"), progress=False))

    # --- a small sweep: three methods, iid and burst, every pretraining path the sweep has
    sweep = EvalDropoutConfig(
        preset="small", methods=["membot_lstm_partial10", "membot_lstm_full", "memoryless"], tasks=["reach-v3"],
        modes=["iid", "burst"], obs_probs=[0.5, 1.0], burst_obs_probs=[0.5, 1.0], burst_mean_outage=3.0, seeds=[0],
        episodes=4, train_steps=12, batch_size=8, demo_episodes=4, dataset_repo_id="local/fp", dataset_root=str(root),
        output_dir=str(work / "sweep_out"), work_dir=str(work / "sweep_work"), workers=1, num_envs=2, progress=False)
    results = run_eval_dropout(sweep)
    import pandas as pd

    episodes = pd.read_csv(results / "episodes.csv")
    out["sweep_episodes"] = json.loads(episodes.to_json(orient="records", double_precision=15))
    out["sweep_checkpoints"] = {m: checkpoint_digest(checkpoint_dir(sweep, m)) for m in sweep.methods}

    # --- a short MetaWorld finetune: burst dropout with p drawn per episode, BC steps, the anchor, an evaluation
    ckpt = checkpoint_dir(sweep, "membot_lstm_full")
    ft = FinetuneConfig(
        policy=PolicySource(str(ckpt)),
        env=FinetuneEnv(task="reach-v3", dropout=DropoutConfig("burst", 0.6, 3.0), p_max=0.9),
        output_dir=str(work / "ft"), demo_repo_id="local/fp", demo_root=str(root), total_env_steps=300,
        learning_starts=150, actor_starts=10, utd=0.25, batch_size=2, critic_dims=[32, 32], bc_batch_size=4,
        eval_every=300, eval_episodes=3, save_every=0, progress=False, seed=1)
    final = finetune(ft)
    out["finetune_log"] = log_rows(work / "ft" / "log.csv")
    out["finetune_policy"] = checkpoint_digest(final)
    state = torch.load(work / "ft" / "finetune_state.pt", weights_only=False)
    out["finetune_critics"] = tensors_digest(state["sac"]["critics"])

    # --- a short robosuite finetune from a scripted Lift demo, with an evaluation on seeded placements
    hdf5 = work / "lift.hdf5"
    record_robomimic(RecordRobomimicConfig(env_name="Lift", episodes=1, output=str(hdf5), progress=False,
                                           valid_fraction=0.0))
    lift_root = convert_robomimic(ConvertRobomimicConfig(file=str(hdf5), root=str(work / "lift"),
                                                         repo_id="local/fp_lift", progress=False))
    lift = pretrain(PretrainConfig(repo_id="local/fp_lift", root=str(lift_root), output_dir=str(work / "lift_pre"),
                                   policy=MembotConfig(observer="gru", **SMALL), steps=3, batch_size=4, save_freq=3,
                                   progress=False))
    out["lift_pretrained"] = checkpoint_digest(lift)
    ft_lift = FinetuneConfig(
        policy=PolicySource(str(lift)),
        env=FinetuneEnv(task="Lift", dropout=DropoutConfig(p=0.8), robosuite_dataset=str(lift_root), horizon=20),
        output_dir=str(work / "ft_lift"), demo_repo_id="local/fp_lift", demo_root=str(lift_root),
        total_env_steps=40, learning_starts=20, actor_starts=0, batch_size=2, critic_dims=[16], eval_every=40,
        eval_episodes=1, save_every=0, progress=False, seed=2)
    out["lift_finetune_log"] = log_rows(work / "ft_lift" / "log.csv") if finetune(ft_lift) else None
    out["lift_finetune_policy"] = checkpoint_digest(work / "ft_lift" / "pretrained_model")
    return out


def cpu_keys() -> list[str]:
    """This machine's reference keys, most specific first: the CPU model (clock suffix dropped) with its family and
    model numbers, then the model name alone. Virtual machines of different generations share a name ("AMD EPYC" on
    family 26 and on the one of the first AMD reference) but not kernels; references taken before the numbers were
    recorded are keyed by name."""
    from membot.machine import cpu_fields, with_family

    try:
        fields = cpu_fields(Path("/proc/cpuinfo").read_text())
    except OSError:
        fields = {}
    name = re.sub(r"\s*@.*$", "", fields.get("model name") or platform.processor())
    return list(dict.fromkeys([with_family(name, fields), name]))


def cpu_model() -> str:
    """The key this machine's fingerprint is added under."""
    return cpu_keys()[0]


def main(argv: list[str]) -> None:
    add = "--add" in argv
    paths = [a for a in argv if a != "--add"]
    target = Path(paths[0]) if paths else None
    if add and target is None:
        raise SystemExit("--add needs the reference file to add this CPU's fingerprint to")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    with tempfile.TemporaryDirectory(prefix="membot-fingerprint-") as tmp:
        os.environ.setdefault("HF_LEROBOT_HOME", str(Path(tmp) / "home"))
        result = fingerprint(Path(tmp))
    by_cpu = json.loads(target.read_text())["by_cpu"] if add and target.exists() else {}
    by_cpu[cpu_model()] = result
    text = json.dumps({"by_cpu": by_cpu}, indent=1, sort_keys=True) + "\n"
    if target is None:
        sys.stdout.write(text)
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(text)


if __name__ == "__main__":
    main(sys.argv[1:])
