"""The README's figures are rendered from results/, and every results folder is reproducible by a named target."""

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parent.parent
RENDER = [sys.executable, str(ROOT / "scripts" / "render_readme.py")]


def test_readme_tables_agree_with_the_results():
    proc = subprocess.run([*RENDER, "--check"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "<!-- generated:headline -->\n|" not in (ROOT / "README.md").read_text()  # blocks are filled, not empty


@pytest.mark.slow  # the README-agrees-with-results check stays in make test
def test_a_changed_result_makes_the_readme_stale(tmp_path):
    results = tmp_path / "results"
    shutil.copytree(ROOT / "results", results, ignore=shutil.ignore_patterns("*.png"))
    readme = tmp_path / "README.md"
    shutil.copy(ROOT / "README.md", readme)
    summary = results / "eval_dropout" / "standard" / "summary.csv"
    frame = pd.read_csv(summary)
    frame.loc[(frame["mode"] == "iid") & (frame["p"] == 0.5), "success_mean"] -= 10
    frame.to_csv(summary, index=False)
    proc = subprocess.run([*RENDER, "--check", f"--readme={readme}", f"--results={results}"], capture_output=True,
                          text=True)
    assert proc.returncode == 1 and "stale" in proc.stderr
    subprocess.run([*RENDER, f"--readme={readme}", f"--results={results}"], check=True)
    assert readme.read_text() != (ROOT / "README.md").read_text()


def test_every_results_folder_has_a_target_named_in_the_readme():
    import subprocess

    readme = (ROOT / "README.md").read_text()
    # make's own database lists every target, those a static pattern rule makes included (make -p; the -q run of
    # target ":" builds nothing)
    database = subprocess.run(["make", "-pRrq", ":"], cwd=ROOT, capture_output=True, text=True).stdout
    targets = set(re.findall(r"^([\w.-]+):", database, re.M))
    named = set(re.findall(r"`make ([\w-]+)`", readme)) | {
        f"bench-{b}" for b in re.findall(r"`(?:make )?bench-(\w+)`", readme)}
    assert {"test", "demo", "results-pixels-steps-seed1001"} <= targets  # the database was read
    for target in sorted(named):
        assert target in targets, f"README names `make {target}`; no such target"
    folders = {p.relative_to(ROOT).as_posix() for p in (ROOT / "results").iterdir() if p.is_dir()}
    folders |= {f"results/eval_dropout/{p.name}" for p in (ROOT / "results" / "eval_dropout").iterdir()}
    folders.discard("results/eval_dropout")
    for folder in folders:
        assert f"`{folder}/`" in readme or f"[`{folder}/`]" in readme, f"{folder} has no reproduce-by-name row"


def test_the_named_sweep_targets_reproduce_the_committed_scales():
    import json

    from membot.evaluation.sweep import EvalDropoutConfig

    paper_rows = re.search(r"^PAPER_ROWS := \[(.*)\]$", (ROOT / "Makefile").read_text(), re.M).group(1).split(",")
    targets = {"standard": EvalDropoutConfig(preset="cpu", protocol="standard"),
               "paper": EvalDropoutConfig(preset="cpu", protocol="paper", methods=paper_rows, modes=["iid"],
                                          train_steps=3000)}
    for name, cfg in targets.items():
        recorded = json.loads((ROOT / "results" / "eval_dropout" / name / "summary.json").read_text())["scale"]
        now = cfg.scale()
        for key in ("methods", "tasks", "modes", "obs_probs", "seeds", "episodes", "train_steps", "batch_size", "lr",
                    "demo_episodes", "burst_mean_outage", "dataset_repo_id"):
            assert now[key] == recorded[key], (name, key, now[key], recorded[key])


def test_rows_set_beside_another_run_must_share_its_test_cells(tmp_path):
    """tuned_beside pools two runs' episodes into one table: runs on other test cells are refused, by field."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from render_readme import tuned_beside

    results = tmp_path / "results"
    for name in ("tuned_tcp", "tuned_tcp_gru"):
        shutil.copytree(ROOT / "results" / "eval_dropout" / name, results / "eval_dropout" / name,
                        ignore=shutil.ignore_patterns("*.png"))
    block = tuned_beside(results, name="tuned_tcp_gru", beside="tuned_tcp")
    rows = [line for line in block.splitlines() if line.startswith("| MEMBOT") or line.startswith("| Memoryless")]
    assert [r.split(" | ")[1] for r in rows[:2]] == ["tuned_tcp_gru", "tuned_tcp"]  # the new row first
    summary = results / "eval_dropout" / "tuned_tcp" / "summary.json"
    meta = json.loads(summary.read_text())
    meta["scale"]["seeds"] = [0, 1]
    summary.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"differ in \['seeds'\]"):
        tuned_beside(results, name="tuned_tcp_gru", beside="tuned_tcp")


def test_every_relative_link_in_the_readme_and_docs_points_at_a_file():
    # the result pages in docs/ hold blocks whose renderers write links from the repository's root
    link = re.compile(r"\]\((?!https?:|#|mailto:)([^)#\s]+)(#[^)]*)?\)")
    documents = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    broken = [f"{doc.relative_to(ROOT)}: {m.group(1)}" for doc in documents
              for m in link.finditer(doc.read_text()) if not (doc.parent / m.group(1)).exists()]
    assert len(documents) > 5 and not broken, broken
