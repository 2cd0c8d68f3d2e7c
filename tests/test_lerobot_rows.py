"""eval-dropout acts a checkpoint of LeRobot's own policies (``lerobot_<type>``, here ACT) as a reference row: the
same episodes as lerobot-eval gives it in the env plugin (and membot trace, step by step), and clear errors where it
cannot act."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.utils.constants import OBS_ENV_STATE

from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld

BIN = Path(sys.executable).parent
SIZE = 16
ENV = {**os.environ, "MUJOCO_GL": "egl"}


def run(args: list, timeout: int = 600, env: dict | None = None) -> None:
    proc = subprocess.run([str(a) for a in args], env=env or ENV, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]


def train_act(repo_id: str, root: Path, out: Path) -> Path:
    """Two steps of a small ACT through lerobot-train (no ImageNet weights here)."""
    run([BIN / "lerobot-train", "--policy.type=act", f"--dataset.repo_id={repo_id}", f"--dataset.root={root}",
         "--policy.pretrained_backbone_weights=null", "--policy.device=cpu", "--policy.push_to_hub=false",
         "--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1",
         "--policy.n_decoder_layers=1", "--policy.use_vae=false", "--policy.chunk_size=5", "--policy.n_action_steps=5",
         "--steps=2", "--batch_size=2", "--num_workers=0", "--save_freq=2", f"--output_dir={out}",
         "--wandb.enable=false"])
    return out / "checkpoints" / "last" / "pretrained_model"


@pytest.fixture(scope="module")
def act_runs(tmp_path_factory) -> dict[str, Path]:
    """A proprioceptive pixel dataset, the same less observation.environment_state (LeRobot's dataset editor), an
    ACT trained on the second, and an untrained ACT of the first's features (the sweep refuses it from its config,
    before it acts)."""
    tmp = tmp_path_factory.mktemp("act")
    root = collect_metaworld(CollectMetaWorldConfig(tasks=["reach-v3"], episodes=2, cameras=["corner2"],
                                                    image_size=SIZE, state="proprio", repo_id="local/act_pix",
                                                    root=str(tmp / "pix"), workers=0, progress=False))
    run([BIN / "lerobot-edit-dataset", "--repo_id=local/act_pix", f"--root={root}", "--new_repo_id=local/act_noenv",
         f"--new_root={tmp / 'noenv'}", "--operation.type=remove_feature",
         "--operation.feature_names=['observation.environment_state']"])
    act = train_act("local/act_noenv", tmp / "noenv", tmp / "act")
    env_state = shutil.copytree(act, tmp / "act_env_state")
    config = json.loads((env_state / "config.json").read_text())
    width = json.loads((root / "meta" / "info.json").read_text())["features"][OBS_ENV_STATE]["shape"]
    config["input_features"][OBS_ENV_STATE] = {"type": "ENV", "shape": width}
    (env_state / "config.json").write_text(json.dumps(config, indent=4))
    ACTPolicy(PreTrainedConfig.from_pretrained(env_state)).save_pretrained(env_state)  # weights of those shapes
    return {"data": root, "act": act, "act_env_state": env_state}


def sweep_args(act_runs: dict[str, Path], work: Path, checkpoint: str = "act", method: str = "lerobot_act") -> list:
    return ["--preset=small", "--tasks=[reach-v3]", f"--methods=[{method}]",
            f"--checkpoints={{{method}: {act_runs[checkpoint]}}}", "--modes=[iid]", "--obs_probs=[0.5,1.0]",
            "--seeds=[0]", "--episodes=2", "--cameras=[corner2]", f"--image_size={SIZE}", "--state=proprio",
            "--dataset_repo_id=local/act_pix", f"--dataset_root={act_runs['data']}", "--workers=1", "--num_envs=2",
            "--camera_dropout=cameras", f"--work_dir={work}", f"--output_dir={work / 'out'}", "--progress=false"]


def test_an_act_checkpoint_is_a_sweep_row_with_lerobot_evals_episodes(act_runs, tmp_path):
    # every side runs as a command in a fresh process, as lerobot-eval does: acted inside this pytest worker, the
    # episodes depended on which tests had run there before (docs/guide.md, reference rows)
    run([BIN / "membot", "eval-dropout", *sweep_args(act_runs, tmp_path / "sweep")])
    out = tmp_path / "sweep" / "out"
    episodes = pd.read_csv(out / "episodes.csv")
    assert set(episodes["method"]) == {"lerobot_act"} and len(episodes) == 4  # 2 p's x 2 episodes
    seen = episodes.groupby("p")["available_fraction"].mean()
    assert seen[1.0] == 1.0 and seen[0.5] < 1.0  # the camera drops at p = 0.5
    assert "LeRobot ACT (trained by lerobot-train)" in (out / "table_intervals.md").read_text()
    assert not (tmp_path / "sweep" / "checkpoints").exists()  # nothing trained: the row is the given checkpoint

    # LeRobot's own loop on the env plugin gives the checkpoint the same two episodes, return for return. One thread,
    # as the sweep's cells act: another thread count rounds ACT's sums otherwise, and MuJoCo's contacts can grow that
    # into a different episode
    run([BIN / "lerobot-eval", f"--policy.path={act_runs['act']}", "--env.type=membot_metaworld",
         "--env.task=reach-v3", "--env.cameras=[corner2]", f"--env.image_size={SIZE}", "--env.state=proprio",
         "--env.dropout.p=0.5", "--env.dropout_group=cameras", "--eval.n_episodes=2", "--eval.batch_size=2",
         "--eval.use_async_envs=false", "--policy.device=cpu", f"--output_dir={tmp_path / 'lerobot_eval'}"],
        env={**ENV, "OMP_NUM_THREADS": "1"})
    theirs = json.loads((tmp_path / "lerobot_eval" / "eval_info.json").read_text())["per_task"][0]["metrics"]
    ours = episodes[episodes["p"] == 0.5].sort_values("episode")["episode_return"]
    np.testing.assert_allclose(ours.to_numpy(), theirs["sum_rewards"], rtol=1e-5)

    # membot trace reruns the row's cells step by step: summed per episode, the sweep's returns
    run([BIN / "membot", "trace", *sweep_args(act_runs, tmp_path / "sweep"),
         f"--trace_output={tmp_path / 'steps.csv'}"])
    steps = pd.read_csv(tmp_path / "steps.csv")
    summed = steps.groupby(["p", "episode"])["reward"].sum()
    np.testing.assert_allclose(summed.to_numpy(), episodes.sort_values(["p", "episode"])["episode_return"], rtol=1e-5)


def test_a_lerobot_row_it_cannot_act_is_refused_naming_why(act_runs, tmp_path):
    from membot.cli.main import _parse
    from membot.evaluation.methods import get_method
    from membot.evaluation.sweep import EvalDropoutConfig, run_eval_dropout
    from membot.evaluation.tuning import TuneDropoutConfig

    with pytest.raises(ValueError, match="'foo' is not a LeRobot policy type other than membot"):
        get_method("lerobot_foo")
    with pytest.raises(ValueError, match="which tune-dropout does not train"):
        TuneDropoutConfig(methods=["lerobot_act"])
    args = sweep_args(act_runs, tmp_path)
    with pytest.raises(ValueError, match="eval-dropout does not train: train it with lerobot-train --policy.type=act"):
        _parse(EvalDropoutConfig, [a for a in args if not a.startswith("--checkpoints=")])
    with pytest.raises(ValueError, match="is a 'act' policy, not 'diffusion'"):
        _parse(EvalDropoutConfig, sweep_args(act_runs, tmp_path, method="lerobot_diffusion"))
    # an ACT that acts on the environment state, which the env does not give
    cfg = _parse(EvalDropoutConfig, sweep_args(act_runs, tmp_path / "env_state", checkpoint="act_env_state"))
    with pytest.raises(ValueError, match=r"acts on \['observation.environment_state'\], which the reach-v3 env"):
        run_eval_dropout(cfg)
    assert not (tmp_path / "env_state" / "out").exists()  # no half-written output


def lerobot_nmse(checkpoint: Path, repo_id: str, root: Path, episode: int, p: float) -> float:
    """A checkpoint's eval-offline error on one episode computed from LeRobot's own pieces alone: the dataset's frames
    as LeRobotDataset gives them, the policy and processors as lerobot-train saved them, every observation zeroed
    where the episode's mask drops the frame."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.constants import ACTION

    from membot.dropout import DropoutConfig, episode_rng, sample_mask

    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    cfg.device = "cpu"
    policy = ACTPolicy.from_pretrained(checkpoint, config=cfg).eval()
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(checkpoint))
    dataset = LeRobotDataset(repo_id, root=root)
    rows = [i for i in range(len(dataset)) if int(dataset.hf_dataset[i]["episode_index"]) == episode]
    seen = sample_mask(DropoutConfig(p=p), len(rows), episode_rng(0, episode))
    actions = torch.stack([dataset.hf_dataset[i][ACTION] for i in range(len(dataset))]).numpy()
    total_var = actions.var(axis=0).sum()
    policy.reset()
    errors = []
    with torch.inference_mode():
        for t, i in enumerate(rows):
            item = dataset[i]
            batch = {k: (item[k] if seen[t] else torch.zeros_like(item[k]))[None] for k in cfg.input_features}
            action = post(policy.select_action(pre({**batch, "task": [item["task"]]}))).numpy()[0]
            errors.append(((action - item[ACTION].numpy()) ** 2).sum())
    return float(np.mean(errors) / total_var)


@pytest.mark.parametrize("checkpoint", ["act", "act_env_state"])
def test_eval_offline_replays_an_act_as_lerobots_own_pieces_act_on_the_dataset(act_runs, tmp_path, checkpoint):
    # ACT on camera and state, and an ACT that also takes observation.environment_state, which eval-offline replays
    # from the dataset and drops with the frame
    from membot.evaluation.offline import EvalOfflineConfig, run_eval_offline

    repo_id, root = ("local/act_noenv", act_runs["data"].parent / "noenv") if checkpoint == "act" else (
        "local/act_pix", act_runs["data"])
    out = run_eval_offline(EvalOfflineConfig(
        checkpoints={checkpoint: str(act_runs[checkpoint])}, dataset_repo_id=repo_id, dataset_root=str(root),
        obs_probs=[0.5, 1.0], output_dir=str(tmp_path / "out"), progress=False))
    rows = pd.read_csv(out / "episodes.csv")
    assert len(rows) == 4 and rows.loc[rows.p == 0.5, "dropped"].sum() > 0  # 2 episodes x 2 p, frames dropped
    for r in rows.itertuples():
        assert r.nmse == pytest.approx(lerobot_nmse(act_runs[checkpoint], repo_id, root, r.episode, r.p), rel=1e-4)


def test_eval_offline_refuses_an_act_whose_environment_state_the_dataset_lacks(act_runs, tmp_path):
    from membot.evaluation.offline import EvalOfflineConfig, run_eval_offline

    cfg = EvalOfflineConfig(checkpoints={"act": str(act_runs["act_env_state"])}, dataset_repo_id="local/act_noenv",
                            dataset_root=str(act_runs["data"].parent / "noenv"), output_dir=str(tmp_path / "out"),
                            progress=False)
    with pytest.raises(ValueError, match="dataset local/act_noenv has no 'observation.environment_state' feature"):
        run_eval_offline(cfg)
    assert not (tmp_path / "out").exists()
