"""Training on several processes with accelerate (LeRobot's multi-GPU path), here as 2 CPU processes over gloo:
`membot train` and `lerobot-train --policy.type=membot` complete, the main process alone writes the checkpoint, and
2 processes of batch B train as 1 process of batch 2B does."""

import json
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import psutil
import torch
from safetensors.torch import load_file

from membot.checkpoints import act, load_pretrained

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parent.parent


# a run here takes well under a minute; a rank that outlives it has hung (seen twice under load, 2026-12-20 and -21:
# rank 1 of lerobot-train waiting on gloo's threads at exit, after end_training and the last checkpoint)
LAUNCH_TIMEOUT_S = 600


def kill_tree(pid: int) -> None:
    """Kill a launcher and every process under it. torch's elastic agent starts each rank in a session of its own,
    so killing the launcher's process group leaves a hung rank alive, holding the pipes that communicate() reads."""
    tree = [psutil.Process(pid)]
    try:
        tree += tree[0].children(recursive=True)
    except psutil.NoSuchProcess:
        pass
    for proc in tree:
        try:
            proc.send_signal(signal.SIGKILL)
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(tree, timeout=30)


def launch(processes: int, port: int, program: str, *args: str,
           timeout_s: float = LAUNCH_TIMEOUT_S) -> subprocess.CompletedProcess:
    """``accelerate launch --multi_gpu --num_processes=N $(which PROGRAM) ARGS``, as LeRobot's guide writes it;
    with --policy.device=cpu the processes train over gloo."""
    cmd = [BIN / "accelerate", "launch", "--multi_gpu", f"--num_processes={processes}", "--num_machines=1",
           "--mixed_precision=no", "--dynamo_backend=no", f"--main_process_port={port}", BIN / program, *args]
    with subprocess.Popen(cmd if processes > 1 else [BIN / program, *args], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True, start_new_session=True) as child:
        try:
            stdout, stderr = child.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            kill_tree(child.pid)
            stdout, stderr = child.communicate()
            raise AssertionError(f"{program} on {processes} processes did not exit in {timeout_s} s: "
                                 f"{stderr[-3000:]}") from None
    proc = subprocess.CompletedProcess(child.args, child.returncode, stdout, stderr)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def common(small_dataset, out: Path, steps: int) -> list[str]:
    cfg, root = small_dataset
    return [f"--config_path={ROOT / 'train.yaml'}", f"--dataset.repo_id={cfg.repo_id}", f"--dataset.root={root}",
            "--policy.device=cpu", "--policy.history=partial", "--policy.history_steps=4", f"--steps={steps}",
            "--save_freq=1", "--log_freq=1", f"--output_dir={out}"]


def weights(out: Path, step: int) -> dict[str, torch.Tensor]:
    return load_file(out / f"checkpoints/{step:06d}/pretrained_model/model.safetensors")


def distance(a: dict, b: dict) -> float:
    return float(torch.cat([(a[k] - b[k]).flatten() for k in a]).norm())


def test_membot_train_on_two_processes_matches_one_process_with_twice_the_batch(small_dataset, tmp_path):
    # no frame masks (they are drawn per rank by design): what is left to compare is the data path and DDP
    no_masks = ["--policy.p_mask_min=0", "--policy.p_mask_max=0"]
    two = launch(2, 29561, "membot", "train", *common(small_dataset, tmp_path / "two", 3), "--batch_size=4", *no_masks)
    launch(1, 0, "membot", "train", *common(small_dataset, tmp_path / "one", 3), "--batch_size=8", *no_masks)
    state = json.loads((tmp_path / "two/checkpoints/000003/training_state/training_step.json").read_text())
    assert state["num_processes"] == 2 and state["batch_size"] == 4
    assert two.stdout.count("checkpoint:") == 1  # the main process reports (and writes) it once
    assert sorted(p.name for p in (tmp_path / "two/checkpoints").iterdir()) == ["000001", "000002", "000003", "last"]
    # Stated tolerance: after 3 steps the two runs' weights differ by under 1% of how far steps 2-3 moved them
    # (measured: 0.2%; float summation order across the all-reduce and Adam's normalisation of tiny gradients)
    moved = distance(weights(tmp_path / "one", 3), weights(tmp_path / "one", 1))
    apart = distance(weights(tmp_path / "one", 3), weights(tmp_path / "two", 3))
    assert moved > 0 and apart < 0.01 * moved, (apart, moved)
    # and the 2-process checkpoint resumes on one process, as any lerobot-train checkpoint does
    saved = tmp_path / "two/checkpoints/last/pretrained_model/train_config.json"
    resumed = subprocess.run([BIN / "membot", "train", f"--config_path={saved}", "--resume=true", "--steps=4"],
                             capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert (tmp_path / "two/checkpoints/000004/pretrained_model/model.safetensors").is_file()


def test_lerobot_train_runs_membot_on_two_processes(small_dataset, tmp_path):
    out = tmp_path / "lt"
    launch(2, 29562, "lerobot-train", *common(small_dataset, out, 2), "--batch_size=4", "--num_workers=0",
           "--wandb.enable=false")
    state = json.loads((out / "checkpoints/000002/training_state/training_step.json").read_text())
    assert state["num_processes"] == 2
    policy, pre, post = load_pretrained(out / "checkpoints/000002/pretrained_model")
    actions = act(policy, pre, post, np.zeros((2, 39), np.float32), "reach-v3")
    assert actions.shape == (2, 4) and np.isfinite(actions).all()


def test_a_hung_rank_in_its_own_session_is_killed_at_the_timeout(tmp_path):
    # what torch's elastic agent does with each rank: a child in a new session that keeps the launcher's pipes open
    script = tmp_path / "hang.py"
    rank = f"import time; time.sleep(600)  # {tmp_path}"  # this test's own, told apart from any other
    script.write_text(f"import subprocess, sys, time\n"
                      f"subprocess.Popen([sys.executable, '-c', {rank!r}], start_new_session=True)\n"
                      f"time.sleep(600)\n")
    raised = []

    def run() -> None:
        try:
            launch(1, 0, "python", str(script), timeout_s=3)
        except AssertionError as err:
            raised.append(str(err))

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout=60)
    assert not thread.is_alive(), "launch() still waits on the pipes of a rank it did not kill"
    assert raised and "did not exit in 3 s" in raised[0]
    left = [p for p in psutil.process_iter(["cmdline", "status"])
            if (p.info["cmdline"] or [])[-1:] == [rank]
            and p.info["status"] != psutil.STATUS_ZOMBIE]
    assert not left
