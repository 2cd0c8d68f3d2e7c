"""Training on several processes with accelerate (LeRobot's multi-GPU path), here as 2 CPU processes over gloo:
`membot train` and `lerobot-train --policy.type=membot` complete, the main process alone writes the checkpoint, and
2 processes of batch B train as 1 process of batch 2B does."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import psutil
import torch
from safetensors.torch import load_file

from membot.checkpoints import act, load_pretrained

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parent.parent


# a run here takes well under a minute (about 25 s beside three busy loops on 2 cores); a rank that outlives it has hung
LAUNCH_TIMEOUT_S = 300
# lerobot-train's ranks exit within seconds of logging the end of training; one still up this long later has hung
END_OF_TRAINING = "End of training"
EXIT_AFTER_END_S = 60


class Hung(AssertionError):
    """A launch that did not exit in time, with what its ranks printed (their Python stacks included: see launch)."""

    def __init__(self, message: str, stderr: str) -> None:
        super().__init__(message)
        self.stderr = stderr


def _wait_dead(proc: psutil.Process, timeout_s: float) -> None:
    """Until ``proc`` has exited: a zombie counts, since its parent (killed next) is the one to reap it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if proc.status() == psutil.STATUS_ZOMBIE:
                return
        except psutil.NoSuchProcess:
            return
        time.sleep(0.05)


def kill_tree(pid: int) -> None:
    """Kill a launcher and every process under it. torch's elastic agent starts each rank in a session of its own,
    so killing the launcher's process group leaves a hung rank alive, holding the pipes that communicate() reads.
    Each process first gets SIGABRT, on which faulthandler (PYTHONFAULTHANDLER, set by launch) prints every
    thread's stack to the stderr we read, so a hang says where it hung."""
    tree = [psutil.Process(pid)]
    try:
        tree += tree[0].children(recursive=True)
    except psutil.NoSuchProcess:
        pass
    for proc in reversed(tree):  # ranks first, one at a time so that their stacks do not interleave
        try:
            proc.send_signal(signal.SIGABRT)
        except psutil.NoSuchProcess:
            continue
        _wait_dead(proc, timeout_s=5)
    for proc in tree:
        try:
            proc.send_signal(signal.SIGKILL)
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(tree, timeout=30)


def launch(processes: int, port: int, program: str, *args: str, timeout_s: float = LAUNCH_TIMEOUT_S,
           exit_after: tuple[str, float] | None = None) -> subprocess.CompletedProcess:
    """``accelerate launch --multi_gpu --num_processes=N $(which PROGRAM) ARGS``, as LeRobot's guide writes it;
    with --policy.device=cpu the processes train over gloo. With ``exit_after=(line, seconds)``, a launch that is
    still running that long after printing ``line`` to stderr counts as hung, well before ``timeout_s``."""
    cmd = [BIN / "accelerate", "launch", "--multi_gpu", f"--num_processes={processes}", "--num_machines=1",
           "--mixed_precision=no", "--dynamo_backend=no", f"--main_process_port={port}", BIN / program, *args]
    with subprocess.Popen(cmd if processes > 1 else [BIN / program, *args], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True, start_new_session=True,
                          env={**os.environ, "PYTHONFAULTHANDLER": "1"}) as child:
        out: list[str] = []
        err: list[str] = []
        ended: list[float] = []  # when stderr first showed exit_after's line
        marker = exit_after[0] if exit_after else None

        def read(stream, lines: list[str], watch: bool) -> None:
            for line in stream:
                lines.append(line)
                if watch and not ended and marker in line:
                    ended.append(time.monotonic())

        readers = [threading.Thread(target=read, args=(child.stdout, out, False), daemon=True),
                   threading.Thread(target=read, args=(child.stderr, err, marker is not None), daemon=True)]
        for reader in readers:
            reader.start()
        start = time.monotonic()
        why = None
        while child.poll() is None and why is None:
            now = time.monotonic()
            if now - start > timeout_s:
                why = f"did not exit in {timeout_s:g} s"
            elif ended and now - ended[0] > exit_after[1]:
                why = f"did not exit in {exit_after[1]:g} s after printing {marker!r}"
            time.sleep(0.1)
        if why is not None:
            kill_tree(child.pid)
        child.wait()
        for reader in readers:
            reader.join(timeout=60)
        stdout, stderr = "".join(out), "".join(err)
        if why is not None:
            raise Hung(f"{program} on {processes} processes {why}: {stderr[-6000:]}", stderr)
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
    args = ("lerobot-train", *common(small_dataset, out, 2), "--batch_size=4", "--num_workers=0",
            "--wandb.enable=false")
    try:
        launch(2, 29562, *args, exit_after=(END_OF_TRAINING, EXIT_AFTER_END_S))
    except Hung as hung:
        # now and then a rank of lerobot-train does not exit after training has ended and its checkpoints are
        # written (1 in 31 quiet runs): freeing the DDP model at the end of train() runs the gloo process group's
        # destructor under the GIL while gloo's thread needs the GIL to free the last barrier's work
        # (pytorch/pytorch#56297; docs/scaling.md). Such a hang gets one more try; a hang before the end, or a
        # second one, fails.
        if END_OF_TRAINING not in hung.stderr:
            raise
        warnings.warn(f"lerobot-train hung at exit after training (pytorch#56297); trying once more: "
                      f"{hung.stderr[-2000:]}", stacklevel=1)
        shutil.rmtree(out)
        launch(2, 29563, *args, exit_after=(END_OF_TRAINING, EXIT_AFTER_END_S))
    state = json.loads((out / "checkpoints/000002/training_state/training_step.json").read_text())
    assert state["num_processes"] == 2
    policy, pre, post = load_pretrained(out / "checkpoints/000002/pretrained_model")
    actions = act(policy, pre, post, np.zeros((2, 39), np.float32), "reach-v3")
    assert actions.shape == (2, 4) and np.isfinite(actions).all()


def test_a_hung_rank_in_its_own_session_is_killed_at_the_timeout(tmp_path):
    # what torch's elastic agent does with each rank: a child in a new session that keeps the launcher's pipes open
    script = tmp_path / "hang.py"
    ready = tmp_path / "ready"  # the rank is up, its faulthandler too, before the launcher's clock can run out
    rank = f"import time; open({str(ready)!r}, 'w').close(); time.sleep(600)"  # this test's own, by its path
    script.write_text(f"import os, subprocess, sys, time\n"
                      f"subprocess.Popen([sys.executable, '-c', {rank!r}], start_new_session=True)\n"
                      f"while not os.path.exists({str(ready)!r}): time.sleep(0.05)\n"
                      f"time.sleep(600)\n")
    raised = []

    def run() -> None:
        try:
            launch(1, 0, "python", str(script), timeout_s=8)
        except Hung as err:
            raised.append(err)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout=60)
    assert not thread.is_alive(), "launch() still waits on the pipes of a rank it did not kill"
    assert raised and "did not exit in 8 s" in str(raised[0])
    # and it says where each process hung: faulthandler's dump, on the SIGABRT before the kill
    assert raised[0].stderr.count("Fatal Python error: Aborted") == 2, raised[0].stderr
    assert f'File "{script}", line 4 in <module>' in raised[0].stderr, raised[0].stderr
    left = [p for p in psutil.process_iter(["cmdline", "status"])
            if (p.info["cmdline"] or [])[-1:] == [rank]
            and p.info["status"] != psutil.STATUS_ZOMBIE]
    assert not left


def test_a_launch_still_up_after_its_last_line_counts_as_hung_before_the_timeout(tmp_path):
    script = tmp_path / "ends.py"
    script.write_text("import sys, time\nprint('training', file=sys.stderr, flush=True)\ntime.sleep(5)\n"
                      "print('all done', file=sys.stderr, flush=True)\ntime.sleep(600)\n")
    start = time.monotonic()
    try:
        launch(1, 0, "python", str(script), timeout_s=120, exit_after=("all done", 2))
    except Hung as hung:
        assert "did not exit in 2 s after printing 'all done'" in str(hung), hung
        assert "all done" in hung.stderr and "Fatal Python error: Aborted" in hung.stderr
    else:
        raise AssertionError("a launch sleeping after its last line passed")
    # the clock starts at the line, not at the launch: 5 s of work, then 2 s of grace
    assert 7 <= time.monotonic() - start < 60
    # and a launch that exits after printing the line passes, its output whole
    script.write_text("import sys\nprint('all done', file=sys.stderr)\nprint('out')\n")
    done = launch(1, 0, "python", str(script), timeout_s=120, exit_after=("all done", 2))
    assert done.stdout == "out\n" and done.stderr == "all done\n"
