"""Summaries, Markdown tables and plots of an eval-dropout sweep, from its per-episode records.

Metrics follow ``docs/protocol.md``: success rate (%) and mean episode return per evaluation seed, then
mean and std over seeds; relative degradation (perf(p) - perf(1.0)) / perf(1.0) in % and retention
perf(p) / perf(1.0), each computed per seed against the same seed's p = 1.0 cell and then averaged.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pandas as pd

from membot.evaluation.methods import EXPERT, LEROBOT_PREFIX, get_method, lerobot_label

# the paper's Table 2, as published (arXiv 2509.11225; results/paper/table2_absolute.csv), kept beside our results
PAPER_TABLE = Path(__file__).resolve().parents[2] / "results" / "paper" / "table2_absolute.csv"
KEYS = ["method", "task", "mode", "p"]


def label(method: str) -> str:
    if method == EXPERT:
        return "Scripted expert"
    if method.startswith(LEROBOT_PREFIX):  # a row already run: its type was checked when it ran
        return lerobot_label(method)
    try:
        return get_method(method).label
    except ValueError:
        return method


def run_keys(records: pd.DataFrame) -> list[str]:
    """The columns naming one run of a cell: its evaluation seed, and its training seed where records pool several
    trainings of each method (``membot tune-dropout --train_seeds``)."""
    return ["train_seed", "seed"] if "train_seed" in records.columns else ["seed"]


def per_seed(records: pd.DataFrame) -> pd.DataFrame:
    """One row per (method, task, mode, p) and run (seed, or training and evaluation seed): success (%), return, and
    both relative to the same run's p = 1.0 cell."""
    runs = run_keys(records)
    g = records.groupby(KEYS + runs, as_index=False).agg(
        success=("success", lambda s: 100.0 * s.mean()), ret=("episode_return", "mean"),
        episodes=("episode", "size"))
    ref = g[np.isclose(g["p"], 1.0)][["method", "task", "mode", *runs, "success", "ret"]]
    g = g.merge(ref.rename(columns={"success": "success_ref", "ret": "ret_ref"}),
                on=["method", "task", "mode", *runs], how="left")
    for metric in ("success", "ret"):
        base = g[f"{metric}_ref"].where(g[f"{metric}_ref"] > 0)
        g[f"{metric}_retention"] = g[metric] / base
        g[f"{metric}_degradation"] = 100.0 * (g[metric] - base) / base
    return g.drop(columns=["success_ref", "ret_ref"])


def summarize(records: pd.DataFrame) -> pd.DataFrame:
    """Mean and std over runs of every per-run metric, one row per (method, task, mode, p); ``seeds`` counts the
    runs (evaluation seeds, times training seeds where records pool several)."""
    g = per_seed(records)
    metrics = ["success", "ret", "success_retention", "success_degradation", "ret_retention", "ret_degradation"]
    agg = g.groupby(KEYS, as_index=False).agg(
        seeds=("episodes", "size"), episodes=("episodes", "sum"),
        **{f"{m}_mean": (m, "mean") for m in metrics}, **{f"{m}_std": (m, lambda x: float(np.std(x))) for m in metrics})
    return agg.sort_values(KEYS).reset_index(drop=True)


def wilson(k: int, n: int) -> tuple[float, float]:
    """The Wilson 95% interval of k successes in n episodes, in proportion units: every interval the tables print,
    and the two rates' intervals the difference and ratio intervals are built from."""
    return _wilson(int(k), int(n))


@functools.cache
def _wilson(k: int, n: int) -> tuple[float, float]:
    """Kept per (k, n): a report asks for the same few counts thousands of times, and scipy's binomtest, which also
    works out a p-value, costs about a millisecond each."""
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def success_intervals(records: pd.DataFrame) -> pd.DataFrame:
    """Success over all episodes of each (method, task, mode, p) cell, pooled over seeds, with its Wilson 95%
    interval: columns successes, episodes, success, success_low, success_high (%)."""
    g = records.groupby(KEYS, as_index=False).agg(successes=("success", "sum"), episodes=("success", "size"))
    cis = [wilson(k, n) for k, n in zip(g["successes"], g["episodes"], strict=True)]
    g["success"] = 100.0 * g["successes"] / g["episodes"]
    g["success_low"] = [100.0 * low for low, _ in cis]
    g["success_high"] = [100.0 * high for _, high in cis]
    return g.sort_values(KEYS).reset_index(drop=True)


def difference_interval(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float]:
    """Newcombe's hybrid score 95% interval for the difference of two success rates, k1/n1 - k2/n2 (Newcombe 1998,
    method 10), in proportion units. Built from each rate's Wilson interval, so it agrees with the tables' intervals
    and stays inside [-1, 1] at rates of 0 or 1, where the normal approximation fails."""
    if min(n1, n2) < 1 or not (0 <= k1 <= n1 and 0 <= k2 <= n2):
        raise ValueError(f"difference_interval needs 0 <= k <= n and n >= 1, got {k1}/{n1} and {k2}/{n2}")
    p1, p2 = k1 / n1, k2 / n2
    (l1, u1), (l2, u2) = wilson(k1, n1), wilson(k2, n2)
    low = p1 - p2 - float(np.hypot(p1 - l1, u2 - p2))
    high = p1 - p2 + float(np.hypot(u1 - p1, p2 - l2))
    return low, high


def ratio_interval(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float]:
    """A 95% interval for the ratio of two success rates, (k1/n1) / (k2/n2): the MOVER-R method of Donner and Zou
    (2012), built from each rate's Wilson interval as ``difference_interval`` is, so it stays sensible at rates near 0
    or 1. It takes the two cells as independent; a retention's two cells share their positions, which makes it err
    wide. The upper end is inf where the denominator's interval reaches 0."""
    if min(n1, n2) < 1 or not (0 <= k1 <= n1 and 0 < k2 <= n2):
        raise ValueError(f"ratio_interval needs 0 <= k1 <= n1 and 0 < k2 <= n2, got {k1}/{n1} and {k2}/{n2}")
    p1, p2 = k1 / n1, k2 / n2
    (l1, u1), (l2, u2) = wilson(k1, n1), wilson(k2, n2)
    low = (p1 * p2 - np.sqrt(max((p1 * p2) ** 2 - l1 * u2 * (2 * p1 - l1) * (2 * p2 - u2), 0.0))) / (
        u2 * (2 * p2 - u2))
    below = l2 * (2 * p2 - l2)
    high = ((p1 * p2 + np.sqrt(max((p1 * p2) ** 2 - u1 * l2 * (2 * p1 - u1) * (2 * p2 - l2), 0.0))) / below
            if below > 0 else float("inf"))
    return (float(low) if low > 0 else 0.0), float(high)


def intervals_markdown(records: pd.DataFrame) -> str:
    """Success (%) [Wilson 95% interval] per task, method and p, pooled over seeds: one table per dropout mode."""
    cells = success_intervals(records)
    order = {m: i for i, m in enumerate(dict.fromkeys(records["method"]))}  # the sweep's own method order
    cells = cells.assign(rank=cells["method"].map(order)).sort_values(["task", "rank", "p"], kind="stable")
    lines = []
    for mode, part in cells.groupby("mode", sort=False):
        ps = sorted(part["p"].unique())
        episodes = sorted(part["episodes"].unique())
        lines += [f"Success (%) [Wilson 95% interval], {mode} dropout, {'/'.join(map(str, episodes))} episodes a "
                  "cell", "", "| task | method | " + " | ".join(f"p={p:.2f}" for p in ps) + " |",
                  "|---|---|" + "---|" * len(ps)]
        for (task, method), rows in part.groupby(["task", "method"], sort=False):
            by_p = rows.set_index("p")
            row = [f"{by_p.loc[p, 'success']:.0f} [{by_p.loc[p, 'success_low']:.0f}-{by_p.loc[p, 'success_high']:.0f}]"
                   if p in by_p.index else "" for p in ps]
            lines.append(f"| {task} | {label(method)} | " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)


def _fmt(mean: float, std: float, digits: int) -> str:
    if not np.isfinite(mean):
        return "n/a"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _block(summary: pd.DataFrame, metric: str, digits: int, higher_is_better: bool = True) -> str:
    """Rows = methods, columns = p, best mean per column in bold."""
    ps = sorted(summary["p"].unique())
    methods = list(dict.fromkeys(summary["method"]))
    pivot_mean = summary.pivot(index="method", columns="p", values=f"{metric}_mean")
    pivot_std = summary.pivot(index="method", columns="p", values=f"{metric}_std")
    best = {p: (pivot_mean[p].max() if higher_is_better else pivot_mean[p].min()) for p in ps}
    lines = ["| method | " + " | ".join(f"p={p:.2f}" for p in ps) + " |", "|---|" + "---|" * len(ps)]
    for m in methods:
        cells = []
        for p in ps:
            mean, std = pivot_mean.loc[m, p], pivot_std.loc[m, p]
            text = _fmt(mean, std, digits)
            if np.isfinite(mean) and np.isclose(mean, best[p]) and len(methods) > 1:
                text = f"**{text}**"
            cells.append(text)
        lines.append(f"| {label(m)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def tables_markdown(summary: pd.DataFrame, header: str) -> dict[str, str]:
    """``table_absolute.md`` (Table 2 layout) and ``table_relative.md`` (appendix layout), per mode and task."""
    out = {"table_absolute.md": [header], "table_relative.md": [header]}
    for mode in sorted(summary["mode"].unique()):
        for task in sorted(summary["task"].unique()):
            s = summary[(summary["mode"] == mode) & (summary["task"] == task)]
            if s.empty:
                continue
            out["table_absolute.md"] += [
                f"## {task}, {mode} dropout", "", "Success rate (%), mean ± std over seeds", "",
                _block(s, "success", 1), "", "Episode return", "", _block(s, "ret", 1), ""]
            out["table_relative.md"] += [
                f"## {task}, {mode} dropout", "",
                "Relative degradation of success (%): (perf(p) - perf(1.0)) / perf(1.0); closest to 0 is best", "",
                _block(s, "success_degradation", 1), "", "Retention of success: perf(p) / perf(1.0)", "",
                _block(s, "success_retention", 2), ""]
    return {k: "\n".join(v) + "\n" for k, v in out.items()}


def method_table(summary: pd.DataFrame, method: str, header: str) -> str:
    """One method's success (%) per task and mode against p: the table a checkpoint's model card shows."""
    s = summary[summary["method"] == method]
    ps = sorted(s["p"].unique())
    lines = [header, "", f"Success rate (%) of {label(method)}, mean ± std over seeds.", "",
             "| task | dropout | " + " | ".join(f"p={p:.2f}" for p in ps) + " |", "|---|---|" + "---|" * len(ps)]
    for (task, mode), g in s.groupby(["task", "mode"]):
        by_p = {round(float(r.p), 4): r for r in g.itertuples()}
        cells = [_fmt(by_p[round(p, 4)].success_mean, by_p[round(p, 4)].success_std, 1)
                 if round(p, 4) in by_p else "-" for p in ps]
        lines.append(f"| {task} | {mode} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def paper_column(p: float) -> str:
    """The paper CSV's column for p: 0.5 -> 'p0.5', 0.55 -> 'p0.55', 1.0 -> 'p1.0'."""
    text = f"{p:.2f}".rstrip("0")
    return f"p{text}0" if text.endswith(".") else f"p{text}"


def paper_comparison(summary: pd.DataFrame, header: str, paper_csv: Path = PAPER_TABLE) -> str | None:
    """Our success beside the paper's Table 2 for the rows and tasks both have (iid dropout: the paper's)."""
    if not paper_csv.is_file():
        return None
    paper = pd.read_csv(paper_csv, comment="#")
    paper = paper[paper["metric"] == "success"]
    ours = summary[summary["mode"] == "iid"]
    by_label = {label(m): m for m in ours["method"].unique()}
    lines = [header, "", "Success rate (%): ours (mean over seeds) / paper. iid dropout, as in the paper.", ""]
    any_row = False
    for task in sorted(paper["task"].unique()):
        ours_task = ours[ours["task"] == f"{task}-v3"]
        rows = paper[(paper["task"] == task) & paper["method"].isin(by_label)]
        if ours_task.empty or rows.empty:
            continue
        ps = sorted(ours_task["p"].unique())
        lines += [f"## {task}", "", "| method | " + " | ".join(f"p={p:.2f}" for p in ps) + " |",
                  "|---|" + "---|" * len(ps)]
        for _, row in rows.iterrows():
            m = by_label[row["method"]]
            cells = []
            for p in ps:
                hit = ours_task[(ours_task["method"] == m) & np.isclose(ours_task["p"], p)]
                theirs = row.get(paper_column(p), np.nan)
                cells.append(f"{hit['success_mean'].iloc[0]:.1f} / {theirs:.1f}" if len(hit) else f"- / {theirs:.1f}")
            lines.append(f"| {row['method']} | " + " | ".join(cells) + " |")
        lines.append("")
        any_row = True
    return "\n".join(lines) + "\n" if any_row else None


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    from membot.data.writing import savefig_atomic

    fig.tight_layout()
    savefig_atomic(fig, path, dpi=110)
    plt.close(fig)
    return path


def plot_sweep(summary: pd.DataFrame, out_dir: Path, title: str) -> list[Path]:
    """Figure 2 layout per mode (per task: success bars + return line vs p; relative degradation below),
    and one retention-vs-p plot over all tasks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    methods = list(dict.fromkeys(summary["method"]))
    colors = {m: plt.cm.tab10(i % 10) for i, m in enumerate(methods)}
    for mode in sorted(summary["mode"].unique()):
        s_mode = summary[summary["mode"] == mode]
        tasks = sorted(s_mode["task"].unique())
        fig, axes = plt.subplots(2, len(tasks), figsize=(4.2 * len(tasks), 6.5), squeeze=False)
        for j, task in enumerate(tasks):
            s = s_mode[s_mode["task"] == task]
            ps = sorted(s["p"].unique())
            width = 0.8 * (min(np.diff(ps)) if len(ps) > 1 else 0.1) / len(methods)
            top, twin, bottom = axes[0, j], axes[0, j].twinx(), axes[1, j]
            for i, m in enumerate(methods):
                sm = s[s["method"] == m].sort_values("p")
                x = sm["p"].to_numpy() + (i - (len(methods) - 1) / 2) * width
                top.bar(x, sm["success_mean"], width, color=colors[m], label=label(m))
                twin.plot(sm["p"], sm["ret_mean"], color=colors[m], marker=".", lw=1)
                bottom.plot(sm["p"], sm["success_degradation_mean"], color=colors[m], marker="o", ms=3)
            top.set_title(task)
            top.set_ylim(0, 105)
            top.set_ylabel("success (%) [bars]")
            twin.set_ylabel("return [lines]")
            bottom.set_xlabel("observation probability p")
            bottom.set_ylabel("relative degradation (%)")
            bottom.axhline(0, color="k", lw=0.5)
        axes[0, 0].legend(fontsize=7, loc="upper left")
        fig.suptitle(f"{title}, {mode} dropout")
        paths.append(_save(fig, out_dir / f"fig_dropout_{mode}.png"))

        fig, ax = plt.subplots(figsize=(6, 4))
        over_tasks = s_mode.groupby(["method", "p"], as_index=False)["success_retention_mean"].mean()
        for m in methods:
            sm = over_tasks[over_tasks["method"] == m].sort_values("p")
            ax.plot(sm["p"], sm["success_retention_mean"], marker="o", ms=3, color=colors[m], label=label(m))
        ax.axhline(0.9, color="grey", ls="--", lw=0.8)
        ax.set_xlabel("observation probability p")
        ax.set_ylabel("success retention, mean over tasks")
        ax.set_title(f"{title}, {mode} dropout")
        ax.legend(fontsize=7)
        paths.append(_save(fig, out_dir / f"fig_retention_{mode}.png"))
    return paths


def plot_success(records: pd.DataFrame, out_dir: Path, title: str) -> list[Path]:
    """Per mode, one panel per task: success (%) against p for every method, with its Wilson 95% band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = success_intervals(records)
    methods = list(dict.fromkeys(records["method"]))
    paths = []
    for mode, part in cells.groupby("mode", sort=True):
        tasks = sorted(part["task"].unique())
        fig, axes = plt.subplots(1, len(tasks), figsize=(4.0 * len(tasks), 3.6), squeeze=False, sharey=True)
        for ax, task in zip(axes[0], tasks, strict=True):
            for i, m in enumerate(methods):
                c = part[(part["task"] == task) & (part["method"] == m)].sort_values("p")
                if c.empty:
                    continue
                color = plt.cm.tab10(i % 10)
                ax.plot(c["p"], c["success"], marker="o", ms=4, color=color, label=label(m))
                ax.fill_between(c["p"], c["success_low"], c["success_high"], color=color, alpha=0.15, lw=0)
            ax.set_title(task)
            ax.set_xlabel("observation probability p")
            ax.set_ylim(-3, 103)
            ax.grid(alpha=0.3)
        axes[0, 0].set_ylabel("success (%), Wilson 95% band")
        axes[0, 0].legend(fontsize=7, loc="lower right")
        fig.suptitle(f"{title}, {mode} dropout")
        paths.append(_save(fig, out_dir / f"fig_success_{mode}.png"))
    return paths
