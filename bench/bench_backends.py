"""Job backends on one machine: the sweep's wall time with the process pool at 1 and 2 workers and with Ray at 2
(make bench-backends), on the `small` preset (seconds of work: Ray's fixed start-up shows) and the `demo` preset
(minutes). Ray runs twice: starting its own instance, and joining one that `ray start` put up before the command
(as on a cluster, where the instance outlives every command).

    python bench/bench_backends.py [--presets small demo] [--repeats 3 1]

Each run is a whole ``membot eval-dropout`` command, as a user runs it: its own imports, pretraining and evaluation
from an empty work folder on the same preset and dataset (collected first, outside the timing), so the runs differ
only in where jobs execute. The Ray run starts and stops its own local instance inside its wall time: that
start-up, and its workers importing the stack (they are spawned, where the pool's are forked), is what the backend
costs; the command starts Ray first and has the workers import the jobs' modules, which its own process never
does. The joining run's instance starts and stops outside its wall time, so what is left is the workers' imports. All
runs of a preset must give the same episodes; the script checks it before writing ``results/bench_backends``. It
also times Ray's fixed costs alone in the same run (start, the workers' first import of the jobs' modules, stop),
which say how much of the overhead no change to our jobs can remove, and each command's CPU time (the cores' busy
time from /proc/stat, so the machine must run nothing else): how much more work a backend makes the cores do.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pandas as pd

from membot.cli.main import JOBS_MODULES
from membot.evaluation.sweep import EvalDropoutConfig, ensure_dataset
from membot.results import machine, ratio_text, write_result

# (backend, workers, joins an instance already running)
RUNS = (("process", 1, False), ("process", 2, False), ("ray", 2, False), ("ray", 2, True))
# small's commands take half a minute, so a few seconds of the machine's own variation move its ratio: the median of
# three runs each; demo's take minutes
REPEATS = {"small": 3, "demo": 1}


def busy_cpu_s() -> float:
    """CPU-seconds this machine has spent busy since boot (every core, every process: /proc/stat's non-idle time).
    A difference over a command is the command's CPU time on an otherwise idle machine, Ray's own processes and
    workers included, which a process-tree count misses once their parent is killed."""
    with open("/proc/stat") as f:
        ticks = [int(v) for v in f.readline().split()[1:]]
    idle = ticks[3] + ticks[4]  # idle and iowait
    return (sum(ticks) - idle) / os.sysconf("SC_CLK_TCK")


def ray_fixed_costs(workers: int = 2) -> dict:
    """Seconds to start a local Ray instance as the sweep does, for ``workers`` fresh worker processes to import
    the jobs' modules at once (a fork pool's workers inherit them loaded), and to stop the instance."""
    import ray

    from membot.parallel import init_ray

    def import_seconds(modules: tuple[str, ...]) -> float:  # nested: Ray ships it by value to workers without this file
        begin = time.perf_counter()
        for module in modules:
            importlib.import_module(module)
        return time.perf_counter() - begin

    cpu = busy_cpu_s()
    start = time.perf_counter()
    init_ray(ray, workers, None)
    started = time.perf_counter()
    remote = ray.remote(num_cpus=1)(import_seconds)
    each = ray.get([remote.remote(JOBS_MODULES) for _ in range(workers)])
    imported = time.perf_counter()
    ray.shutdown()
    stopped = time.perf_counter()
    return {"start_s": round(started - start, 1), "workers_import_s": round(imported - started, 1),
            "import_s_per_worker": [round(t, 1) for t in each], "stop_s": round(stopped - imported, 1),
            "total_s": round(stopped - start, 1), "cpu_s": round(busy_cpu_s() - cpu, 1), "workers": workers,
            "modules": list(JOBS_MODULES)}


@contextlib.contextmanager
def running_instance(workers: int) -> Iterator[str]:
    """A Ray head that ``ray start`` runs in the foreground on loopback, with a temp dir of its own (no other
    instance sees it), until the block ends; yields its address for ``--ray_address``."""
    with tempfile.TemporaryDirectory(prefix="mbray", dir="/tmp") as tmp:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        head = subprocess.Popen([str(Path(sys.executable).with_name("ray")), "start", "--head", "--block",
                                 f"--port={port}", f"--num-cpus={workers}", "--include-dashboard=false",
                                 "--disable-usage-stats", "--node-ip-address=127.0.0.1"],
                                env={**os.environ, "RAY_TMPDIR": tmp, "RAY_worker_niceness": "0"},
                                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 120
            while not (Path(tmp) / "ray" / "ray_current_cluster").exists():
                if head.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("ray start --head did not come up")
                time.sleep(0.2)
            time.sleep(2)  # its agents finish starting, as on a cluster that has been up a while
            yield f"127.0.0.1:{port}"
        finally:
            head.terminate()  # ray start --block stops the processes it started
            head.wait(120)


def run_command(cfg: EvalDropoutConfig, log_file: Path) -> Path:
    """``membot eval-dropout`` for ``cfg``'s preset, backend, workers, Ray address and folders, in a fresh process (the
    venv's console script beside this interpreter); its output goes to ``log_file``, whose tail a failure shows."""
    exe = Path(sys.executable).with_name("membot")
    if not exe.is_file():
        raise FileNotFoundError(f"{exe} is missing: install the project (make install) before make bench-backends")
    args = [str(exe), "eval-dropout", f"--preset={cfg.preset}", f"--backend={cfg.backend}", f"--workers={cfg.workers}",
            f"--output_dir={cfg.output_dir}", f"--work_dir={cfg.work_dir}", "--progress=false"]
    if cfg.ray_address:
        args.append(f"--ray_address={cfg.ray_address}")
    with open(log_file, "w") as log:
        done = subprocess.run(args, stdout=log, stderr=subprocess.STDOUT)
    if done.returncode:
        tail = log_file.read_text()[-3000:]
        raise RuntimeError(f"{' '.join(args)} exited with {done.returncode}; the end of its output:\n{tail}")
    return Path(cfg.output_dir)


def run_name(backend: str, workers: int, joined: bool) -> str:
    return f"{backend}{workers}" + ("_joined" if joined else "")


def time_preset(preset: str, tmp: str, repeats: int) -> dict:
    """Each backend's command ``repeats`` times, interleaved (pool 1, pool 2, Ray, Ray joining, pool 1, ...) so that
    a slow spell of the machine falls on every backend alike; a backend's wall time is the median of its repeats.
    The joining run's instance is started before its clock and stopped after it."""
    def cfg(backend: str, workers: int, joined: bool = False, address: str | None = None) -> EvalDropoutConfig:
        name = f"{preset}_{run_name(backend, workers, joined)}"
        return EvalDropoutConfig(preset=preset, backend=backend, workers=workers, ray_address=address,
                                 output_dir=f"{tmp}/{name}/out", work_dir=f"{tmp}/{name}/work", progress=False)

    ensure_dataset(cfg("process", 1))
    walls: dict[tuple[str, int, bool], list[float]] = {run: [] for run in RUNS}
    cpus: dict[tuple[str, int, bool], list[float]] = {run: [] for run in RUNS}
    first = None  # the first run's episodes: every backend and repeat must give them
    for repeat in range(repeats):
        for backend, workers, joined in RUNS:
            name = run_name(backend, workers, joined)
            with running_instance(workers) if joined else contextlib.nullcontext() as address:
                busy, start = busy_cpu_s(), time.perf_counter()
                out = run_command(cfg(backend, workers, joined, address), Path(tmp) / f"{preset}_{name}.log")
                walls[(backend, workers, joined)].append(round(time.perf_counter() - start, 1))
                cpus[(backend, workers, joined)].append(round(busy_cpu_s() - busy, 1))
            frame = pd.read_csv(out / "episodes.csv")
            first = frame if first is None else first
            pd.testing.assert_frame_equal(first, frame, obj=f"{preset} episodes of {name}, repeat {repeat + 1}")
            print(preset, name, walls[(backend, workers, joined)][-1], "s,", cpus[(backend, workers, joined)][-1],
                  "CPU-s", flush=True)
            shutil.rmtree(Path(tmp) / f"{preset}_{name}")
    runs = [{"backend": b, "workers": w, "joined": j, "wall_s": round(statistics.median(walls[(b, w, j)]), 1),
             "walls_s": walls[(b, w, j)], "cpu_s": round(statistics.median(cpus[(b, w, j)]), 1),
             "cpus_s": cpus[(b, w, j)]} for b, w, j in RUNS]
    wall = {(r["backend"], r["workers"], r["joined"]): r["wall_s"] for r in runs}
    cpu = {(r["backend"], r["workers"], r["joined"]): r["cpu_s"] for r in runs}
    scale = cfg("process", 1).scale()
    pool = wall[("process", 2, False)]
    return {"preset": preset, "runs": runs, "repeats": repeats, "episodes": len(first),
            "ray_over_pool": round(wall[("ray", 2, False)] / pool, 3),
            "ray_overhead_s": round(wall[("ray", 2, False)] - pool, 1),
            "ray_extra_cpu_s": round(cpu[("ray", 2, False)] - cpu[("process", 2, False)], 1),
            "ray_joined_over_pool": round(wall[("ray", 2, True)] / pool, 3),
            "ray_joined_overhead_s": round(wall[("ray", 2, True)] - pool, 1),
            "pool_speedup_1_to_2": round(wall[("process", 1, False)] / pool, 3),
            "scale": {k: scale[k] for k in ("tasks", "methods", "obs_probs", "seeds", "episodes", "train_steps")}}


def markdown(payload: dict) -> str:
    """results/bench_backends.md from its payload (``--render`` rewrites it from the committed JSON)."""
    presets, fixed, m, command = (payload[k] for k in ("presets", "ray_fixed_costs", "machine", "command"))
    sections = []
    for p in presets:
        sc = p["scale"]
        table = "\n".join(f"| {r['backend']}{' (joins a running instance)' if r['joined'] else ''} | {r['workers']} | "
                          f"{r['wall_s']:.1f} | "
                          f"{', '.join(f'{t:.1f}' for t in r['walls_s'])} | {r['cpu_s']:.1f} |" for r in p["runs"])
        pool = next(r for r in p["runs"] if (r["backend"], r["workers"]) == ("process", 2))
        pool_use = pool["cpu_s"] / (m["cores"] * pool["wall_s"])  # how full the pool kept the cores
        own, joined = ratio_text(p["ray_over_pool"], 1.2), ratio_text(p["ray_joined_over_pool"], 1.2)
        sections.append(f"""## Preset `{p['preset']}`

{len(sc['tasks'])} tasks, {len(sc['methods'])} methods, p in {sc['obs_probs']}, {len(sc['seeds'])} seed(s) x
{sc['episodes']} episodes, {sc['train_steps']} pretraining steps; {p['episodes']} episodes, identical on every
backend and repeat (checked). Each command ran {p['repeats']} time(s), interleaved across backends; the wall time is
the median. CPU time is what the machine's cores spent busy during the command (/proc/stat; the machine ran nothing
else), median over repeats: Ray's own processes and its workers included.

| backend | workers | wall time (s) | each run (s) | CPU time (s) |
|---|---|---|---|---|
{table}

- Ray over the process pool, 2 workers each: **{own}** the wall time, {p['ray_overhead_s']:.0f} s
  more (target <= 1.2x: **{'met' if p['ray_over_pool'] <= 1.2 else 'missed'}**); Ray's fixed costs alone (below) are
  {fixed['total_s']:.0f} s. Its command kept the cores busy {p['ray_extra_cpu_s']:.0f} CPU-seconds longer than the
  pool's ({pool['cpu_s']:.0f}): {p['ray_extra_cpu_s'] / m['cores']:.0f} s of all {m['cores']} cores, where the pool's
  run kept them {pool_use:.0%} busy (the rest is where extra work can fit without lengthening the run).
- Ray joining an instance already up: **{joined}**, {p['ray_joined_overhead_s']:.0f} s more
  (target <= 1.2x: **{'met' if p['ray_joined_over_pool'] <= 1.2 else 'missed'}**): what is left when the instance
  outlives the command, as on a cluster.
- Process pool, 1 -> 2 workers: **{p['pool_speedup_1_to_2']:.2f}x** faster on {m['cores']} cores.
""")
    # payloads before 2026-12-24's light Ray driver name one module, which the driver imported too
    modules = " and ".join(f"`{name}`" for name in fixed.get("modules") or [fixed["module"]])
    light = "" if "modules" in fixed else " (before 2026-12-24 it imported them too, beside the workers)"
    md = (f"# Job backends (`make bench-backends`)\n\nCommand: `{command}`. Machine: {m['cpu']}, {m['cores']} "
          "cores. Each run is a whole `membot eval-dropout` command (its own imports included) that trains and "
          "evaluates from an empty work folder; the first Ray run starts and stops its own local instance inside its "
          "wall time, the second joins one that `ray start --head` put up before the command.\n\n"
          + "\n".join(sections) + f"""
## Ray's fixed costs, timed alone

Starting the local instance {fixed['start_s']:.1f} s; {fixed['workers']} fresh workers importing {modules}
at once {fixed['workers_import_s']:.1f} s (each {fixed['import_s_per_worker']} s; LeRobot, torchvision and torch make
most of it, and a fork pool's workers inherit them loaded); stopping {fixed['stop_s']:.1f} s:
**{fixed['total_s']:.1f} s** in all and {fixed['cpu_s']:.1f} CPU-seconds (the two imports, and the instance's own
processes: GCS, raylet, dashboard server, agents, monitors), paid once per run whatever its size.
`membot eval-dropout --backend=ray` starts the instance first and has the workers import the modules meanwhile
(`membot.parallel.warm_workers`), while its own process imports none of them{light}; on {m['cores']} cores the
workers' imports still take CPU time the fork pool does not spend.
""")
    return md


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--presets", nargs="+", default=["small", "demo"])
    parser.add_argument("--repeats", type=int, nargs="+", default=None,
                        help=f"runs of each command per preset, in --presets order (default {REPEATS})")
    parser.add_argument("--render", action="store_true",
                        help="rewrite results/bench_backends.md from results/bench_backends.json; time nothing")
    args = parser.parse_args()
    if args.render:
        from membot.data.writing import write_text_atomic
        from membot.results import RESULTS

        payload = json.loads((RESULTS / "bench_backends.json").read_text())
        write_text_atomic(RESULTS / "bench_backends.md",
                          markdown(payload).rstrip("\n") + f"\n\nWall time: {payload['wall_time_s']:.0f} s.\n")
        return
    repeats = args.repeats or [REPEATS.get(p, 1) for p in args.presets]
    if len(repeats) != len(args.presets) or min(repeats) < 1:
        raise SystemExit(f"--repeats {repeats}: one count >= 1 per preset of --presets {args.presets}")
    with tempfile.TemporaryDirectory() as tmp:
        presets = [time_preset(p, tmp, r) for p, r in zip(args.presets, repeats, strict=True)]
    fixed = ray_fixed_costs()
    print("ray fixed costs", fixed, flush=True)
    m = machine()
    command = "python bench/bench_backends.py" + (
        f" --presets {' '.join(args.presets)}" if args.presets != ["small", "demo"] else "") + (
        f" --repeats {' '.join(map(str, args.repeats))}" if args.repeats else "")
    payload = {"benchmark": "backends", "command": command, "timing": "whole membot eval-dropout commands",
               "presets": presets, "target_ray_over_pool": 1.2,
               "ray_fixed_costs": fixed, "machine": m}
    md = markdown(payload)
    write_result("bench_backends", payload, md)
    print(md)


if __name__ == "__main__":
    main()
