"""Job backends: the process pool (default, no Ray) and Ray tasks on a local instance the test starts and stops on
loopback give the same sweep, and a Ray run resumes from the cells another run logged."""

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from membot.evaluation.sweep import EvalDropoutConfig, checkpoint_dir, read_cells, run_eval_dropout
from membot.parallel import init_ray, job_runner


def _square(x: int) -> int:
    return x * x


def _report_then_square(args) -> int:
    x, counts = args
    counts.set(x, 10 * x)
    return x * x


def _square_or_fail(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative job {x}")
    return x * x


def _tens(result: int) -> list[int]:
    """Each result under 10 starts one more job."""
    return [10 * result] if result < 10 else []


def _die_once(marker: str) -> str:
    """Kills its worker process the first time (as a lost node would), succeeds when run again."""
    import os

    if not Path(marker).exists():
        Path(marker).write_text("died once")
        os._exit(1)
    return "done"


def test_the_process_backend_never_imports_ray():
    code = ("import sys; from membot.parallel import job_runner\n"
            "with job_runner('process', workers=2, slots=2) as r: out = sorted(r.map(abs, [-1, -2]))\n"
            "assert out == [1, 2], out; assert 'ray' not in sys.modules, 'ray imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("workers", [1, 2])
def test_process_runner_yields_every_result_and_counts_steps(workers):
    with job_runner("process", workers=workers, slots=4) as runner:
        assert sorted(runner.map(_report_then_square, [(i, runner.steps) for i in range(4)])) == [0, 1, 4, 9]
        assert runner.steps.total() == 10 * (0 + 1 + 2 + 3)  # written in the workers, read here


@pytest.mark.parametrize("workers", [1, 2])
def test_process_runner_runs_the_jobs_that_results_start_and_passes_on_a_failure(workers):
    with job_runner("process", workers=workers) as runner:
        # 1 -> 1 starts 10 -> 100; 2 -> 4 starts 40 -> 1600; 100 and 1600 start nothing
        assert sorted(runner.map_then(_square_or_fail, [1, 2], _tens)) == [1, 4, 100, 1600]
    with pytest.raises(ValueError, match="negative job -3"), job_runner("process", workers=workers) as runner:
        list(runner.map_then(_square_or_fail, [1], lambda r: [-3] if r == 1 else []))


def test_a_bad_backend_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="backend='dask' must be one of"):
        EvalDropoutConfig(backend="dask", output_dir=str(tmp_path / "o"))
    with pytest.raises(ValueError, match="ray_address='auto' needs backend=ray"):
        EvalDropoutConfig(ray_address="auto", output_dir=str(tmp_path / "o"))


def test_results_finishing_in_any_order_come_back_in_index_order():
    from membot.parallel import in_index_order

    arrivals = [(2, "c"), (0, "a"), (3, "d"), (1, "b")]
    seen = []
    order = in_index_order(iter(arrivals))
    seen.append(next(order))  # index 0 arrived second: it goes out as soon as it has come, before 1 has
    assert seen == [(0, "a")]
    assert seen + list(order) == [(0, "a"), (1, "b"), (2, "c"), (3, "d")]
    with pytest.raises(ValueError, match=r"results \[2\] arrived, but result 1 never did"):
        list(in_index_order([(0, "a"), (2, "c")]))
    with pytest.raises(ValueError, match="result 0 arrived twice"):
        list(in_index_order([(0, "a"), (0, "a")]))


ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance (2 CPUs, loopback) for the module's tests; runners join it instead of starting one.
    Its workers import this module's jobs from the tests folder."""
    init_ray(ray, 2, None, runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).parent)}})
    yield
    ray.shutdown()


def _niceness(_) -> int:
    import os

    return os.nice(0)


def test_the_local_ray_instances_workers_run_at_normal_priority(local_ray):
    """Ray's default renices workers to 15, which starves its tasks beside any other busy process."""
    assert ray.get([ray.remote(num_cpus=1)(_niceness).remote(i) for i in range(2)]) == [0, 0]


def test_ray_runner_yields_every_result_and_counts_steps(local_ray):
    import time

    with job_runner("ray", workers=2, slots=4) as runner:
        assert sorted(runner.map(_report_then_square, [(i, runner.steps) for i in range(4)])) == [0, 1, 4, 9]
        deadline = time.monotonic() + 10  # the jobs' reports are fire-and-forget: they may land just after
        while runner.steps.total() != 60 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert runner.steps.total() == 60
    assert ray.is_initialized()  # a runner leaves an instance it did not start running


def test_ray_runner_runs_the_jobs_that_results_start(local_ray):
    with job_runner("ray", workers=2) as runner:
        assert sorted(runner.map_then(_square_or_fail, [1, 2], _tens)) == [1, 4, 100, 1600]


def test_a_task_whose_ray_worker_dies_runs_again(local_ray, tmp_path):
    marker = tmp_path / "marker"
    with job_runner("ray", workers=2) as runner:
        assert list(runner.map(_die_once, [str(marker)])) == ["done"]
    assert marker.read_text() == "died once"


def test_ray_backend_gives_the_process_pools_sweep_and_resumes_from_its_log(small_dataset, local_ray, tmp_path):
    cfg_ds, root = small_dataset

    def cfg(backend: str, name: str) -> EvalDropoutConfig:
        return EvalDropoutConfig(
            preset="small", methods=["membot_lstm_partial10", "memoryless"], tasks=["reach-v3"],
            obs_probs=[0.5, 1.0], modes=["iid"], seeds=[0, 1], episodes=3, train_steps=20, batch_size=8,
            dataset_repo_id=cfg_ds.repo_id, dataset_root=str(root), workers=2, num_envs=3, backend=backend,
            output_dir=str(tmp_path / name / "out"), work_dir=str(tmp_path / name / "work"), progress=False)

    pool = run_eval_dropout(cfg("process", "pool"))
    on_ray = cfg("ray", "ray")
    first = run_eval_dropout(on_ray)
    expected = pd.read_csv(pool / "episodes.csv")
    pd.testing.assert_frame_equal(expected, pd.read_csv(first / "episodes.csv"))
    for method in on_ray.methods:  # trained as Ray tasks, to the same weights
        a = (checkpoint_dir(cfg("process", "pool"), method) / "model.safetensors").read_bytes()
        assert a == (checkpoint_dir(on_ray, method) / "model.safetensors").read_bytes()
    assert json.loads((first / "summary.json").read_text())["backend"] == "ray"

    # a driver restarted after half the cells: Ray runs only the other half, and the tables do not change
    log = tmp_path / "ray" / "work" / "cells.jsonl"
    rows = read_cells(log)
    log.write_text("".join(json.dumps(r) + "\n" for r in rows[: len(rows) // 2]))
    again = run_eval_dropout(on_ray)
    assert json.loads((again / "summary.json").read_text())["reused_cells"] == len(rows) // 2
    assert len(read_cells(log)) == len(rows)
    pd.testing.assert_frame_equal(expected, pd.read_csv(again / "episodes.csv"))


def test_warmed_ray_workers_hold_the_jobs_module_when_the_jobs_come():
    """What the command line's early Ray start relies on: Ray reuses the workers that imported the module."""
    code = ("import sys, ray; from membot.parallel import init_ray, warm_workers; init_ray(ray, 2, None)\n"
            "assert 'membot.rotations' not in sys.modules\n"
            "ray.get(warm_workers(ray, 'membot.rotations', 2))\n"
            "def loaded(_): return 'membot.rotations' in sys.modules\n"
            "print('loaded', ray.get([ray.remote(num_cpus=1)(loaded).remote(i) for i in range(4)])); ray.shutdown()")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "loaded [True, True, True, True]" in proc.stdout.splitlines(), proc.stdout


def test_a_command_without_an_address_stays_private_beside_ray_start_and_ray_address_joins(tmp_path):
    """Where `ray start` left a cluster running, ray.init() alone would join it (and refuse num_cpus): a command
    without --ray_address starts its own instance of its own size; RAY_ADDRESS, as `ray job submit` sets it for
    the command it runs, joins that cluster. The head's temp dir is the test's, so no other Ray instance sees it."""
    import os
    import socket
    import tempfile
    import time

    tmp = tempfile.mkdtemp(prefix="mbray", dir="/tmp")  # Ray's socket paths must stay short
    env = {**os.environ, "RAY_TMPDIR": tmp}
    env.pop("RAY_ADDRESS", None)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    head = subprocess.Popen([str(Path(sys.executable).with_name("ray")), "start", "--head", "--block", f"--port={port}",
                             "--num-cpus=3", "--include-dashboard=false", "--disable-usage-stats",
                             "--node-ip-address=127.0.0.1"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    try:
        address_file = Path(tmp) / "ray" / "ray_current_cluster"
        deadline = time.monotonic() + 120
        while not address_file.exists() and head.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert address_file.exists(), "ray start --head did not come up"
        code = ("import os, ray; from membot.parallel import init_ray\n"
                "init_ray(ray, 1, None); print('private', ray.cluster_resources()['CPU']); ray.shutdown()\n"
                f"os.environ['RAY_ADDRESS'] = '127.0.0.1:{port}'\n"
                "init_ray(ray, 1, None); print('joined', ray.cluster_resources()['CPU']); ray.shutdown()")
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        lines = proc.stdout.splitlines()
        assert "private 1.0" in lines and "joined 3.0" in lines, proc.stdout
    finally:
        head.terminate()  # ray start --block stops the processes it started
        head.wait(120)
