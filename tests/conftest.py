"""Test setup: no Hub, and a private LeRobot home so tests never touch the user's cache."""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

# Before anything imports lerobot or huggingface_hub: both read these at import time.
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("HF_LEROBOT_HOME", tempfile.mkdtemp(prefix="membot-test-lerobot-home-"))
os.environ.setdefault("MUJOCO_GL", "egl")
# One BLAS/OpenMP thread per process: `make test` runs two pytest workers on CI's two cores, and the tests' models are
# small, where a second thread per process costs more in contention than it gains (it slowed one finetuning test 5x).
# Subprocesses the tests start inherit it.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402

from membot.data.metaworld import CollectMetaWorldConfig, collect_metaworld  # noqa: E402


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """2 tasks x 3 standard-protocol episodes, collected once per session with one worker process."""
    root = tmp_path_factory.mktemp("ds") / "mw_small"
    cfg = CollectMetaWorldConfig(
        tasks=["reach-v3", "drawer-close-v3"], episodes=3, repo_id="local/mw_small", root=str(root),
        progress=False,
    )
    return cfg, collect_metaworld(cfg)


@pytest.fixture
def membot_cli(capsys):
    """``membot ARGV`` -> (exit status, stderr). In this process by default: ``main`` returns the status the
    executable exits with and prints the same message, without an interpreter start (5-8 s of imports); with
    ``executable=True`` as the installed command, as a user runs it."""
    def run(argv: list, executable: bool = False) -> tuple[int, str]:
        argv = [str(a) for a in argv]
        if executable:
            proc = subprocess.run([str(Path(sys.executable).with_name("membot")), *argv], capture_output=True,
                                  text=True)
            return proc.returncode, proc.stderr
        from membot.cli.main import main

        capsys.readouterr()  # what the test printed before
        code = main(argv)
        return code, capsys.readouterr().err

    return run
