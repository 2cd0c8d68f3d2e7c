"""Hub round trip against a Hub-compatible server on loopback (``tests/hub_server.py``).

Push a collected dataset (``membot collect metaworld --push``) and a checkpoint (``lerobot-train
--policy.push_to_hub`` and ``membot push policy``), then load both back by repo id into clean caches in
fresh processes, and check that arrays, config, weights and actions are identical. The token must never
appear in any output or written file.
"""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from hub_server import LocalHub
from safetensors.torch import load_file

TOKEN = "hf_membotTestToken0123456789SECRET"
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def hub():
    with LocalHub({TOKEN: "alice"}) as server:
        yield server


def run(args, env, timeout=600, ok=True):
    proc = subprocess.run([str(a) for a in args], env=env, capture_output=True, text=True, timeout=timeout)
    if ok:
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert TOKEN not in proc.stdout and TOKEN not in proc.stderr
    return proc


def hub_env(hub, home: Path, token: str | None = TOKEN, offline: bool = False) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("HF_", "HUGGINGFACE"))}
    env.update(HF_ENDPOINT=hub.endpoint, HF_HOME=str(home / "hf"), HF_LEROBOT_HOME=str(home / "lerobot"),
               HF_HUB_OFFLINE="1" if offline else "0", HF_HUB_DISABLE_TELEMETRY="1",
               HF_HUB_DISABLE_XET="1", PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    if token:
        env["HF_TOKEN"] = token
    return env


def assert_token_absent(*roots: Path) -> None:
    needle = TOKEN.encode()
    for root in roots:
        for f in root.rglob("*"):
            if f.is_file() and f.name != "token":  # `hf auth login` stores it in HF_HOME/token on purpose
                assert needle not in f.read_bytes(), f


def test_dataset_push_and_load_back_identical(hub, tmp_path):
    env = hub_env(hub, tmp_path / "pusher")
    root = tmp_path / "ds"
    out = run([BIN / "membot", "collect", "metaworld", "--tasks=[reach-v3]", "--episodes=2",
               "--repo_id=alice/mw-reach", f"--root={root}", "--push=true", "--private=true", "--progress=false"], env)
    assert "pushed dataset alice/mw-reach" in out.stdout
    repo = hub.state.repos[("dataset", "alice/mw-reach")]
    assert repo.private and "v3.0" in repo.tags  # LeRobot's push tags the codebase version
    main = repo.commits[repo.branches["main"]]
    card = main["README.md"].decode()
    assert "standard" in card and "reach-v3" in card and "expert success" in card.lower()

    # a fresh process with an empty cache loads it by repo id alone
    reader = hub_env(hub, tmp_path / "reader")
    code = ("from lerobot.datasets.lerobot_dataset import LeRobotDataset; import numpy as np, sys; "
            "ds = LeRobotDataset('alice/mw-reach', video_backend='pyav'); "
            "t = ds.hf_dataset.with_format('numpy'); "
            "np.savez(sys.argv[1], obs=np.asarray(t['observation.state']), act=np.asarray(t['action']), "
            "ep=np.asarray(t['episode_index']), n=len(ds))")
    run([sys.executable, "-c", code, tmp_path / "back.npz"], reader)
    back = np.load(tmp_path / "back.npz")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    local = LeRobotDataset("alice/mw-reach", root=root, video_backend="pyav").hf_dataset.with_format("numpy")
    np.testing.assert_array_equal(back["obs"], np.asarray(local["observation.state"]))
    np.testing.assert_array_equal(back["act"], np.asarray(local["action"]))
    np.testing.assert_array_equal(back["ep"], np.asarray(local["episode_index"]))
    # offline: what is cached still loads (membot.hub.open_dataset: lerobot 0.6.1 asks the Hub for version
    # tags before opening a cached download by repo id)
    offline = code.replace("from lerobot.datasets.lerobot_dataset import LeRobotDataset",
                           "from membot.hub import open_dataset as LeRobotDataset")
    run([sys.executable, "-c", offline, tmp_path / "offline.npz"], hub_env(hub, tmp_path / "reader", offline=True))
    np.testing.assert_array_equal(np.load(tmp_path / "offline.npz")["obs"], back["obs"])
    # membot train opens it the same way: by repo id, offline, from the cache
    run([BIN / "membot", "train", f"--config_path={Path(__file__).resolve().parent.parent / 'train.yaml'}",
         "--dataset.repo_id=alice/mw-reach", "--steps=1", "--batch_size=2", "--save_freq=1",
         f"--output_dir={tmp_path / 'trained'}"], hub_env(hub, tmp_path / "reader", offline=True))
    assert (tmp_path / "trained" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
    # without the token the private repo is invisible, with a clear message
    denied = run([sys.executable, "-c", code, tmp_path / "x.npz"], hub_env(hub, tmp_path / "anon", token=None),
                 ok=False)
    assert denied.returncode != 0
    assert_token_absent(root, tmp_path / "reader", tmp_path / "anon")


def push_from_lerobot_train(hub, small_dataset, tmp_path: Path) -> Path:
    """lerobot-train with --policy.push_to_hub=true into alice/membot-test; returns the local checkpoint."""
    cfg_ds, root = small_dataset
    out_dir = tmp_path / "train"
    run([BIN / "lerobot-train", f"--dataset.repo_id={cfg_ds.repo_id}", f"--dataset.root={root}",
         "--dataset.video_backend=pyav", "--policy.type=membot", "--policy.device=cpu", "--policy.history=partial",
         "--policy.history_steps=4", "--policy.push_to_hub=true", "--policy.repo_id=alice/membot-test",
         "--steps=4", "--batch_size=4", "--num_workers=0", "--save_freq=4", "--wandb.enable=false",
         f"--output_dir={out_dir}"], hub_env(hub, tmp_path / "pusher"))
    return out_dir / "checkpoints" / "last" / "pretrained_model"


# load each checkpoint in argv[3:] (repo ids or folders) in one process and act from reset on the observations in
# argv[1]; the actions of each go to argv[2]/<its last path part>.npy
LOAD_AND_ACT = ("import sys, numpy as np; from pathlib import Path\n"
                "from membot.checkpoints import load_pretrained, act\n"
                "obs = np.load(sys.argv[1])\n"
                "for name in sys.argv[3:]:\n"
                "    p, pre, post = load_pretrained(name); p.reset()\n"
                "    np.save(Path(sys.argv[2]) / (name.split('/')[-1] + '.npy'), "
                "np.stack([act(p, pre, post, o, 'reach-v3') for o in obs]))")


def test_checkpoint_push_from_lerobot_train_and_membot_push_load_back_identical(hub, small_dataset, tmp_path):
    cfg_ds, root = small_dataset
    env = hub_env(hub, tmp_path / "pusher")
    ckpt = push_from_lerobot_train(hub, small_dataset, tmp_path)
    repo = hub.state.repos[("model", "alice/membot-test")]
    files = repo.commits[repo.branches["main"]]
    assert {"config.json", "model.safetensors", "README.md", "policy_preprocessor.json"} <= set(files)
    card = files["README.md"].decode()
    assert "## MEMBOT" in card and cfg_ds.repo_id in card and '"observer": "lstm"' in card

    # the card carries an eval-dropout table when the checkpoint has one; membot push policy sends it
    (ckpt / "eval_dropout.md").write_text("| method | p=0.50 |\n|---|---|\n| MEMBOT | 42.0 |\n")
    run([BIN / "membot", "push", "policy", f"--path={ckpt}", "--repo_id=alice/membot-pushed",
         f"--dataset_repo_id={cfg_ds.repo_id}"], env)
    pushed = hub.state.repos[("model", "alice/membot-pushed")]
    assert "| MEMBOT | 42.0 |" in pushed.commits[pushed.branches["main"]]["README.md"].decode()

    # load both back by repo id in a fresh process and act on fixed observations
    obs = np.random.default_rng(0).normal(size=(6, 2, 39)).astype(np.float32)
    np.save(tmp_path / "obs.npy", obs)
    reader = hub_env(hub, tmp_path / "reader")
    run([sys.executable, "-c", LOAD_AND_ACT, tmp_path / "obs.npy", tmp_path, "alice/membot-test",
         "alice/membot-pushed"], reader)
    from membot.checkpoints import act, load_pretrained

    policy, pre, post = load_pretrained(ckpt)
    policy.reset()
    local = np.stack([act(policy, pre, post, o, "reach-v3") for o in obs])
    for name in ("membot-test", "membot-pushed"):
        np.testing.assert_array_equal(np.load(tmp_path / f"{name}.npy"), local)
    cache = next((tmp_path / "reader" / "hf").rglob("model.safetensors"))
    for k, v in load_file(ckpt / "model.safetensors").items():
        torch.testing.assert_close(load_file(cache)[k], v, rtol=0, atol=0)
    assert json.loads(next((tmp_path / "reader" / "hf").rglob("config.json")).read_text())["type"] == "membot"
    assert_token_absent(tmp_path / "train", tmp_path / "reader")


# load a checkpoint (argv[1]) and act on each task's episodes in obs.npz (argv[2]: task -> (episodes, steps, D)),
# from reset; the actions per task go to argv[3]
ACT_PER_TASK = ("import sys, numpy as np; from membot.checkpoints import load_pretrained, act; "
                "p, pre, post = load_pretrained(sys.argv[1]); obs = np.load(sys.argv[2]); out = {}\n"
                "for task in obs.files:\n"
                "    p.reset(); out[task] = np.stack([act(p, pre, post, o, task) for o in obs[task]])\n"
                "np.savez(sys.argv[3], **out)")


@pytest.mark.slow  # adapting (test_adapt.py) and the checkpoint round trip through the Hub stay in make test
def test_an_adapted_checkpoint_keeps_its_new_head_and_input_map_through_the_hub(hub, small_dataset, tmp_path):
    """A pretrained belief adapted to a new task (head + fitted input map) pushes and acts the same by repo id."""
    from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld

    cfg_ds, root = small_dataset
    local_env = hub_env(hub, tmp_path / "local", token=None, offline=True)
    run([BIN / "membot", "train", f"--dataset.repo_id={cfg_ds.repo_id}", f"--dataset.root={root}",
         "--policy.type=membot", "--policy.device=cpu", "--policy.history=partial", "--policy.history_steps=4",
         "--policy.push_to_hub=false", "--steps=2", "--batch_size=4", "--save_freq=2",
         f"--output_dir={tmp_path / 'pre'}"], local_env)
    push = collect_metaworld(CollectMetaWorldConfig(tasks=["push-v3"], episodes=1, repo_id="local/push_hub",
                                                    root=str(tmp_path / "push"), progress=False))
    run([BIN / "membot", "train", f"--policy.path={tmp_path / 'pre/checkpoints/last/pretrained_model'}",
         "--dataset.repo_id=local/push_hub", f"--dataset.root={push}", '--policy.new_tasks=["push-v3"]',
         "--policy.freeze_belief=true", "--policy.device=cpu", "--policy.push_to_hub=false", "--steps=2",
         "--batch_size=4", "--save_freq=2", f"--output_dir={tmp_path / 'adapted'}"], local_env)
    ckpt = tmp_path / "adapted/checkpoints/last/pretrained_model"
    assert json.loads((ckpt / "config.json").read_text())["mapped_tasks"] == ["push-v3"]
    run([BIN / "membot", "push", "policy", f"--path={ckpt}", "--repo_id=alice/membot-adapted",
         "--dataset_repo_id=local/push_hub"], hub_env(hub, tmp_path / "pusher"))
    obs = np.random.default_rng(1).normal(size=(5, 2, 39)).astype(np.float32)
    np.savez(tmp_path / "obs.npz", **{"push-v3": obs, "reach-v3": obs})
    run([sys.executable, "-c", ACT_PER_TASK, "alice/membot-adapted", tmp_path / "obs.npz", tmp_path / "hub.npz"],
        hub_env(hub, tmp_path / "reader"))
    run([sys.executable, "-c", ACT_PER_TASK, ckpt, tmp_path / "obs.npz", tmp_path / "local.npz"], local_env)
    by_hub, local = np.load(tmp_path / "hub.npz"), np.load(tmp_path / "local.npz")
    for task in ("push-v3", "reach-v3"):
        np.testing.assert_array_equal(by_hub[task], local[task])
    assert not np.allclose(by_hub["push-v3"], by_hub["reach-v3"])  # the new task acts with its own head


def test_a_multi_source_checkpoint_acts_on_each_source_through_the_hub(hub, small_dataset, tmp_path):
    """A policy trained on a `membot combine` dataset (MetaWorld 39/4 + a 19/7 source) acts the same by repo id."""
    from synthetic_sources import synthetic_source

    from membot.data.combine import CombineConfig, combine
    from membot.training.train import main as membot_train

    _, mw = small_dataset
    robot = synthetic_source(tmp_path / "robot", "stack", (19, 7))
    mix = combine(CombineConfig(sources={"metaworld": str(mw), "robot": str(robot)}, repo_id="local/mix_hub",
                                root=str(tmp_path / "mix"), progress=False))
    ckpt = membot_train(["--dataset.repo_id=local/mix_hub", f"--dataset.root={mix}", "--policy.type=membot",
                         "--policy.device=cpu", "--policy.history=partial", "--policy.history_steps=4",
                         "--policy.push_to_hub=false", "--steps=2", "--batch_size=4", "--save_freq=2",
                         "--num_workers=0", f"--output_dir={tmp_path / 'multi'}"], progress=False)
    run([BIN / "membot", "push", "policy", f"--path={ckpt}", "--repo_id=alice/membot-multi",
         "--dataset_repo_id=local/mix_hub"], hub_env(hub, tmp_path / "pusher"))
    rng = np.random.default_rng(4)
    np.savez(tmp_path / "obs.npz", **{"reach-v3": rng.normal(size=(4, 2, 39)).astype(np.float32),
                                      "stack": rng.normal(size=(4, 2, 19)).astype(np.float32)})
    run([sys.executable, "-c", ACT_PER_TASK, "alice/membot-multi", tmp_path / "obs.npz", tmp_path / "hub.npz"],
        hub_env(hub, tmp_path / "reader"))
    from membot.checkpoints import act, load_pretrained

    policy, pre, post = load_pretrained(ckpt)
    by_hub, obs = np.load(tmp_path / "hub.npz"), np.load(tmp_path / "obs.npz")
    for task, width in (("reach-v3", 4), ("stack", 7)):
        policy.reset()
        local = np.stack([act(policy, pre, post, o, task) for o in obs[task]])
        assert local.shape == (4, 2, width)
        np.testing.assert_array_equal(by_hub[task], local)


@pytest.mark.slow
def test_a_pushed_checkpoint_runs_by_repo_id_in_every_command(hub, small_dataset, tmp_path):
    cfg_ds, root = small_dataset
    local = push_from_lerobot_train(hub, small_dataset, tmp_path)
    obs = np.random.default_rng(0).normal(size=(6, 2, 39)).astype(np.float32)
    np.save(tmp_path / "obs.npy", obs)
    reader = hub_env(hub, tmp_path / "reader")
    from membot.checkpoints import act, load_pretrained

    # --policy.path=user/name in lerobot-eval, and eval-dropout on a checkpoint named by repo id
    run([BIN / "lerobot-eval", "--policy.path=alice/membot-test", "--env.type=membot_metaworld",
         "--env.task=reach-v3", "--env.episode_length=10", "--eval.n_episodes=1", "--eval.batch_size=1",
         "--policy.device=cpu", f"--output_dir={tmp_path / 'le'}"], reader)
    run([BIN / "membot", "eval-dropout", "--methods=[membot_lstm_partial10]", "--tasks=[reach-v3]",
         "--checkpoints={membot_lstm_partial10: alice/membot-test}", "--obs_probs=[0.5,1.0]", "--episodes=2",
         "--workers=1", f"--output_dir={tmp_path / 'ev'}", f"--work_dir={tmp_path / 'evw'}", "--progress=false"],
        reader)
    assert (tmp_path / "ev" / "table_absolute.md").is_file()
    # eval-offline on a checkpoint and a dataset both named by repo id gives the local run's errors
    run([BIN / "membot", "push", "dataset", f"--path={root}", "--repo_id=alice/small-demos"],
        hub_env(hub, tmp_path / "pusher"))
    offline = ["--obs_probs=[0.5]", "--episodes=[1,4]", "--progress=false"]
    run([BIN / "membot", "eval-offline", "--checkpoints={membot: alice/membot-test}",
         "--dataset_repo_id=alice/small-demos", f"--output_dir={tmp_path / 'off_hub'}", *offline], reader)
    run([BIN / "membot", "eval-offline", f"--checkpoints={{membot: {local}}}", f"--dataset_repo_id={cfg_ds.repo_id}",
         f"--dataset_root={root}", f"--output_dir={tmp_path / 'off_local'}", *offline], reader)
    hub_rows, local_rows = (pd.read_csv(tmp_path / d / "episodes.csv") for d in ("off_hub", "off_local"))
    assert len(hub_rows) == 2 and hub_rows.dropped.sum() > 0
    pd.testing.assert_frame_equal(hub_rows, local_rows)
    # --policy.path=user/name continues training in lerobot-train, and starts membot finetune
    run([BIN / "lerobot-train", f"--dataset.repo_id={cfg_ds.repo_id}", f"--dataset.root={root}",
         "--dataset.video_backend=pyav", "--policy.path=alice/membot-test", "--policy.device=cpu",
         "--policy.push_to_hub=false", "--steps=1", "--batch_size=4", "--num_workers=0", "--save_freq=1",
         "--wandb.enable=false", f"--output_dir={tmp_path / 'cont'}"], reader)
    cont = json.loads((tmp_path / "cont" / "checkpoints" / "000001" / "pretrained_model" / "config.json").read_text())
    assert cont["type"] == "membot" and cont["history"] == "partial" and cont["history_steps"] == 4
    run([BIN / "membot", "finetune", "--policy.path=alice/membot-test", "--env.task=reach-v3",
         "--total_env_steps=20", "--learning_starts=10", "--batch_size=4", "--seq_len=2", "--burn_in=1",
         "--critic_dims=[16]", "--eval_every=0", "--save_every=0", "--progress=false",
         f"--output_dir={tmp_path / 'ft'}"], reader)
    assert (tmp_path / "ft" / "pretrained_model" / "model.safetensors").is_file()
    # the finetuned checkpoint pushes the same way and loads back by repo id
    run([BIN / "membot", "push", "policy", f"--path={tmp_path / 'ft' / 'pretrained_model'}",
         "--repo_id=alice/membot-finetuned"], reader)
    run([sys.executable, "-c", LOAD_AND_ACT, tmp_path / "obs.npy", tmp_path, "alice/membot-finetuned"],
        hub_env(hub, tmp_path / "reader2"))
    policy, pre, post = load_pretrained(tmp_path / "ft" / "pretrained_model")
    policy.reset()
    np.testing.assert_array_equal(np.load(tmp_path / "membot-finetuned.npy"),
                                  np.stack([act(policy, pre, post, o, "reach-v3") for o in obs]))
    assert_token_absent(tmp_path / "train", tmp_path / "reader", tmp_path / "ev", tmp_path / "evw", tmp_path / "le",
                        tmp_path / "cont", tmp_path / "ft")


@pytest.mark.parametrize("case", ["bad_token", "no_token", "offline", "local_repo_id", "unreachable"])
def test_push_errors_are_clear_and_never_show_the_token(hub, tmp_path, case):
    env = hub_env(hub, tmp_path, token={"bad_token": TOKEN[:-3] + "XXX", "no_token": None}.get(case, TOKEN),
                  offline=case == "offline")
    if case == "unreachable":  # a loopback port nothing listens on
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            env["HF_ENDPOINT"] = f"http://127.0.0.1:{s.getsockname()[1]}"
    repo_id = "local/ds" if case == "local_repo_id" else "alice/never"
    proc = run([BIN / "membot", "collect", "metaworld", "--tasks=[reach-v3]", "--episodes=1", f"--repo_id={repo_id}",
                f"--root={tmp_path / 'ds'}", "--push=true", "--progress=false"], env, ok=False)
    assert proc.returncode == 2
    expected = {"bad_token": "rejected the token", "no_token": "no Hugging Face token",
                "offline": "offline mode", "local_repo_id": "not a Hub repo id",
                "unreachable": f"cannot reach the Hub at {env['HF_ENDPOINT']}: ConnectError"}[case]
    assert expected in proc.stderr, proc.stderr
    assert TOKEN[:-3] not in proc.stderr + proc.stdout
    assert not (tmp_path / "ds").exists()  # checked before collecting: nothing written


def test_pushing_a_folder_that_holds_no_dataset_is_a_clear_error(hub, tmp_path):
    proc = run([BIN / "membot", "push", "dataset", f"--path={tmp_path / 'nothing'}", "--repo_id=alice/never"],
               hub_env(hub, tmp_path), ok=False)
    assert proc.returncode == 2
    assert f"no LeRobot dataset at {tmp_path / 'nothing'} (no meta/info.json)" in proc.stderr, proc.stderr


def test_missing_repo_is_a_clear_error(hub, tmp_path):
    proc = run([BIN / "membot", "eval-dropout", "--methods=[memoryless]", "--tasks=[reach-v3]",
                "--checkpoints={memoryless: alice/does-not-exist}", f"--output_dir={tmp_path / 'o'}",
                f"--work_dir={tmp_path / 'w'}"], hub_env(hub, tmp_path), ok=False)
    assert proc.returncode == 2
    assert "no such model repo on the Hub" in proc.stderr, proc.stderr
