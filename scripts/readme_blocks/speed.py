"""The speed and scaling blocks: `make bench`'s table, the Ray/process-pool comparison and the GPU estimate."""

from __future__ import annotations

import json
from pathlib import Path


def _whole_commands(backends: dict) -> bool:
    """Whether bench_backends timed whole commands (results before that timed calls in one warm process)."""
    return backends.get("timing", "").startswith("whole")


def _eval_ratio(bench: dict) -> str:
    """A sweep-vs-raw figure, its repeats' ratios when it has several, and 'missed' with three digits where the
    two-digit ratio would read as the target."""
    text = (f"{bench['sweep_steps_per_s']:.0f} vs {bench['raw_steps_per_s']:.0f} steps/s = "
            f"{bench['ratio_sweep_over_raw']:.2f}x")
    if len(bench.get("ratios_of_repeats", [])) > 1:
        text += " (median of repeats " + ", ".join(f"{r:.2f}" for r in bench["ratios_of_repeats"]) + ")"
    if not bench["met"]:
        text += f", missed: {bench['sweep_steps_per_s'] / bench['raw_steps_per_s']:.3f}"
    return text


def speed(results: Path) -> str:
    """The benchmark figures, each from its results/bench_*.json."""
    b = {name: json.loads((results / f"bench_{name}.json").read_text())
         for name in ("collect", "eval", "eval_robosuite", "train", "robomimic", "finetune", "membot_train")}
    train = b["train"]
    rows_latency = train["select_action_latency_batch10"]
    latency = [r["median_ms"] for r in rows_latency if r["history"] == "full"]
    lstm_k10 = [r["median_ms"] for r in rows_latency if r["observer"] == "lstm" and r["history"].startswith("partial")]
    steps = {(r["observer"], r["window"]): r["steps_per_s"] for r in train["train_step"]}
    loads = {r["window"]: r for r in train["data_loading"]}
    scans = train["diag_ssm_scan"]
    ups = {r["batch"]: r["updates_per_s"] for r in b["finetune"]["updates"]}
    mt = b["membot_train"]
    backends = json.loads((results / "bench_backends.json").read_text())
    gpu = _gpu_bench(results)
    render = json.loads((results / "bench_render.json").read_text())
    pix = json.loads((results / "bench_pixels.json").read_text())
    gpu_steps = {(r["observer"], r["window"]): r["steps_per_s"] for r in gpu["train_steps_per_s"]}
    p30_file = results / "bench_eval_robosuite_partial30.json"
    p30 = json.loads(p30_file.read_text()) if p30_file.is_file() else None
    rows = [
        ("`bench-collect`: collection vs raw expert + `env.step`",
         f"{b['collect']['collect_fps_workers1']:.0f} vs {b['collect']['raw_expert_step_fps']:.0f} frames/s = "
         f"{b['collect']['ratio_collect_over_raw']:.2f}x", f">= {b['collect']['target_ratio']}x"),
        ("`bench-eval`: sweep rollout vs raw `env.step` replaying its actions", _eval_ratio(b["eval"]),
         f">= {b['eval']['target_ratio']}x"),
        ("`bench-eval-robosuite`: the same on robosuite Lift", _eval_ratio(b["eval_robosuite"]),
         f">= {b['eval_robosuite']['target_ratio']}x"),
        *([("`bench-eval-robosuite-partial30`: the same with a 30-frame window (MEMBOT-LSTM (Partial-30))",
            _eval_ratio(p30), f">= {p30['target_ratio']}x")] if p30 else []),
        ("`bench-train`: diag_ssm scan vs its autograd loop, length 150, batch "
         + " / ".join(str(r["batch"]) for r in scans),
         " / ".join(f"{r['recurrence_speedup']:.1f}x" for r in scans) + " (whole observer: "
         + " / ".join(f"{r['speedup']:.1f}x" for r in scans) + ")", ">= 5x (the scan)"),
        ("`bench-train`: `select_action`, 10 envs, median",
         f"{min(latency):.3f}-{max(latency):.3f} ms, full history" + (f"; LSTM K=10: {lstm_k10[0]:.3f} ms" if lstm_k10
                                                                     else ""),
         "< 2 ms"),
        ("`bench-train`: train step (model only), batch 256, LSTM window 10 / 150",
         f"{steps[('lstm', 10)]:.2f} / {steps[('lstm', 150)]:.2f} steps/s", ""),
        ("`bench-train`: a batch of 256 windows, LeRobot's loader vs in-memory windows, window 10 / 150",
         " / ".join(f"{loads[w]['batch_s']:.3f} s vs {1e3 * loads[w]['memory_batch_s']:.2f} ms "
                    f"({loads[w]['batch_s'] / loads[w]['memory_batch_s']:.0f}x)" for w in (10, 150)), ""),
        (f"`bench-membot-train`: `membot train` vs `lerobot-train`, same config, {mt['window']} history, batch "
         f"{mt['batch_size']}", f"{mt['runs']['membot']['steps_per_s']:.2f} vs "
         f"{mt['runs']['lerobot-train']['steps_per_s']:.2f} steps/s = {mt['speedup']:.1f}x", ""),
        ("`bench-render`: MetaWorld camera frames/s (" + ", ".join(f"{r['camera']} {r['size']}" for r in
         render["render"]) + "); expert loop with corner2 vs states only",
         ", ".join(f"{r['fps']:.0f}" for r in render["render"]) + f"; {render['expert_corner2_fps']:.0f} vs "
         f"{render['expert_state_fps']:.0f} frames/s", ""),
        (f"`bench-pixels`: pretraining samples/s, pixels ({pix['camera']} {pix['image_size']}, proprioception) vs "
         "states, " + " / ".join(r["method"] for r in pix["training"]) + "; sweep env steps/s, pixel env vs states",
         " / ".join(f"{r['pixel_samples_per_s']:.0f} vs {r['state_samples_per_s']:.0f} ({r['ratio']:.2f}x)"
                    for r in pix["training"]) + f"; {pix['eval_pixel_steps_per_s']:.0f} vs "
         f"{pix['eval_state_steps_per_s']:.0f} ({pix['eval_pixel_steps_per_s'] / pix['eval_state_steps_per_s']:.2f}x)",
         ""),
        ("`bench-robomimic`: scripted experts over 50 episodes",
         ", ".join(f"{k} {100 * v['success_rate']:.0f}%" for k, v in b["robomimic"]["experts"].items()),
         " / ".join(f">= {100 * v['target']:.0f}%" for v in b["robomimic"]["experts"].values())),
        ("`bench-finetune`: acting; SAC updates by batch",
         f"{b['finetune']['acting_env_steps_per_s']:.0f} env steps/s; "
         + ", ".join(f"{k}: {v:.1f}/s" for k, v in ups.items()), ""),
        ("`bench-backends`: sweep wall time"
         + (" (whole commands)" if _whole_commands(backends) else "")
         + ", Ray vs process pool (2 workers), preset "
         + " / ".join(f"`{p['preset']}`" for p in backends["presets"]) + "; the pool, 1 -> 2 workers",
         " / ".join(_times(p["ray_over_pool"]) for p in backends["presets"])
         + (" (joining a running instance: " + " / ".join(_times(p["ray_joined_over_pool"]) for p in
                                                            backends["presets"]) + ")"
            if "ray_joined_over_pool" in backends["presets"][0] else "") + "; "
         + " / ".join(f"{p['pool_speedup_1_to_2']:.2f}x faster" for p in backends["presets"]), "<= 1.2x"),
        (f"`bench-gpu` on {gpu['device']}: LSTM pretraining, batch 256, window 10 / 150; `--preset=full` estimate, "
         "1 machine", f"{gpu_steps[('lstm', 10)]:.2f} / {gpu_steps[('lstm', 150)]:.2f} steps/s; "
         f"{gpu['full_preset_estimate']['machines']['1']['total_h']:.0f} h", ""),
    ]
    lines = ["| benchmark | figure | target |", "|---|---|---|"] + [f"| {a} | {f} | {t} |" for a, f, t in rows]
    return "\n".join(lines) + "\n"


def _gpu_bench(results: Path) -> dict:
    """``make bench-gpu``'s newest figures, from a CUDA run when one is committed, else from the CPU run."""
    for device in ("cuda", "cpu"):
        path = results / f"bench_gpu_{device}.json"
        if path.is_file():
            return json.loads(path.read_text())
    raise FileNotFoundError(f"no results/bench_gpu_*.json under {results}: run make bench-gpu")


def _repeats(preset: dict) -> str:
    """' (median of N runs)' where bench_backends repeated a preset's commands (results before that ran each once)."""
    n = preset.get("repeats", 1)
    return f" (median of {n})" if n > 1 else ""


def _times(ratio: float, target: float = 1.2) -> str:
    from membot.results import ratio_text

    return ratio_text(ratio, target)


def scaling(results: Path) -> str:
    """docs/scaling.md: the backends' wall times, pretraining and rollout throughput, the full preset's estimate."""
    b = json.loads((results / "bench_backends.json").read_text())
    f = b["ray_fixed_costs"]
    g = _gpu_bench(results)
    runs = "\n".join(f"| `{p['preset']}` ({p['episodes']} episodes) | {r['backend']}"
                     f"{' (joins a running instance)' if r.get('joined') else ''} | {r['workers']} | "
                     f"{r['wall_s']:.1f}{_repeats(p)} |" for p in b["presets"] for r in p["runs"])

    def ratio(p: dict, key: str = "") -> str:
        r = p[f"ray{key}_over_pool"]
        extra = p[f"ray{key}_overhead_s"]
        return (f"`{p['preset']}` **{_times(r, b['target_ray_over_pool'])}** ({abs(extra):.0f} s "
                f"{'more' if extra >= 0 else 'less'}: "
                f"{'met' if r <= b['target_ray_over_pool'] else 'missed'})")

    ratios = "; ".join(ratio(p) for p in b["presets"])
    if "ray_joined_over_pool" in b["presets"][0]:
        ratios += (". Joining an instance that `ray start --head` put up before the command, as on a cluster: "
                   + "; ".join(ratio(p, "_joined") for p in b["presets"]))
    speedups = "; ".join(f"`{p['preset']}` **{p['pool_speedup_1_to_2']:.2f}x**" for p in b["presets"])
    cpu = ""
    if "ray_extra_cpu_s" in b["presets"][0]:  # since 2026-12-22 the benchmark also counts the cores' busy time
        cpu = ("\nCounted as the cores' busy time, Ray's command costs more work, not only more waiting: "
               + "; ".join(f"`{p['preset']}` {p['ray_extra_cpu_s']:.0f} CPU-seconds more than the pool's" for p in
                           b["presets"])
               + f" (its spawned workers' imports and its own processes; {f['cpu_s']:.0f} CPU-seconds timed alone).")
    steps = {(r["observer"], r["window"]): r["steps_per_s"] for r in g["train_steps_per_s"]}
    observers = list(dict.fromkeys(o for o, _ in steps))
    train = "\n".join(f"| {o} | {steps[(o, 10)]:.2f} | {steps[(o, 150)]:.2f} |" for o in observers)
    e = g["full_preset_estimate"]
    est = "\n".join(f"| {n} | {v['train_h']:.1f} | {v['eval_h']:.1f} | {v['total_h']:.1f} |"
                     for n, v in e["machines"].items())
    what = ("a whole `membot eval-dropout` command, its imports included, that" if _whole_commands(b)
            else "one warm call that")
    return f"""**Backends** (`make bench-backends`, {b['machine']['cpu']}, {b['machine']['cores']} cores; each run is
{what} trains and evaluates from an empty work folder, the same episodes on every backend):

| preset | backend | workers | wall time (s) |
|---|---|---|---|
{runs}

Ray (its own local instance, started inside the run) over the process pool at 2 workers, target <=
{b['target_ray_over_pool']}x: {ratios}. The pool from 1 to 2 workers: {speedups} faster.
Ray's fixed costs, timed alone in the same run: start {f['start_s']:.1f} s, {f['workers']} fresh workers importing
the jobs' modules (LeRobot, torchvision, torch; a fork pool's workers inherit them) {f['workers_import_s']:.1f} s,
stop {f['stop_s']:.1f} s: {f['total_s']:.1f} s a run, whatever its size, so the ratio falls as runs grow.{cpu}

**Pretraining steps/s, batch {g['batch']}, on {g['device']}** ({g['card']}; `make bench-gpu`):

| observer | window 10 | window 150 |
|---|---|---|
{train}

Sweep rollout on {g['device']}, one process: **{g['rollout_env_steps_per_s_per_process']:.0f} env steps/s**.

**Estimated wall time of `--preset=full`** at these rates ({e['train_jobs']} pretraining jobs of 10,000 steps,
{e['cells']:,} cells x {e['episodes_per_cell']} episodes x {e['mean_episode_length']} steps, {e['workers_per_machine']}
worker processes a machine; model only, no start-up):

| machines | pretraining (h) | evaluation (h) | total (h) |
|---|---|---|---|
{est}

[results/bench_backends.md](../results/bench_backends.md), [results/bench_gpu_{g['device'].split(':')[0]}.md]\
(../results/bench_gpu_{g['device'].split(':')[0]}.md)
"""
