"""Every `membot` command answers --help with its options (help text comes from the configs' comments)."""

from pathlib import Path

import pytest

from membot.cli.main import COMMANDS, main


@pytest.mark.parametrize("command", sorted(COMMANDS), ids=" ".join)
def test_every_command_prints_its_help(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([*command, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "usage:" in out and "--" in out.split("usage:", 1)[1]


def test_finetune_help_keeps_percent_signs_from_comments(capsys):
    with pytest.raises(SystemExit):
        main(["finetune", "--help"])
    assert "their success (%)" in capsys.readouterr().out


@pytest.mark.parametrize("value, parsed", [("chosen on validation: 3000 steps", "chosen on validation: 3000 steps"),
                                           ('"already: quoted"', "already: quoted"), ("plain", "plain")])
def test_a_text_option_with_a_colon_stays_text(value, parsed):
    # draccus reads option values as YAML, where "a: b" is a mapping; a text field keeps the words as typed
    from membot.cli.main import _parse
    from membot.evaluation.sweep import EvalDropoutConfig

    cfg = _parse(EvalDropoutConfig, [f"--selection_note={value}", "--device=null", "--tasks=[reach-v3]"])
    assert cfg.selection_note == parsed and cfg.device is None and cfg.tasks == ["reach-v3"]


def test_the_command_line_loads_neither_torch_nor_lerobot_until_a_command_needs_them():
    """`membot --help` and the backend check below take milliseconds: the commands import their stack themselves."""
    import subprocess
    import sys

    code = ("import sys; from membot.cli.main import _ray_options, main\n"
            "assert _ray_options(['--backend=ray']) == (2, None)\n"
            "heavy = sorted(m for m in ('torch', 'lerobot', 'ray', 'membot.hub') if m in sys.modules)\n"
            "assert not heavy, heavy")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_a_hub_error_from_a_command_is_one_line_of_text(tmp_path, capsys):
    # membot.hub is imported by the command, not by the command line: its HubError is still a user's error
    code = main(["push", "dataset", "--repo_id=local/not_a_hub_id", f"--path={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("membot push dataset: error: ") and err.count("\n") == 1, err
    assert "offline mode is on" in err or "is not a Hub repo id" in err, err


@pytest.mark.parametrize("args, expected", [
    (["--backend=ray"], (2, None)),
    (["--backend", "ray", "--workers", "3", "--preset=small"], (3, None)),
    (["--backend=ray", "--workers=4", "--ray_address=auto"], (4, "auto")),
    (["--backend=ray", "--ray_address=null"], (2, None)),
    (["--backend=process", "--workers=4"], None),
    ([], None),
    (["--backend=ray", "--help"], None),
    (["--backend=ray", "--config_path=run.yaml"], None),  # the file may set the workers: Ray starts later
    (["--backend=ray", "--workers=many"], None),  # left to the config's own error
])
def test_the_ray_backend_is_read_off_the_command_line_before_the_config(args, expected):
    from membot.cli.main import _ray_options

    assert _ray_options(args) == expected


def test_info_summarizes_a_local_dataset_and_names_a_missing_one(small_dataset, membot_cli, capsys, tmp_path):
    cfg, root = small_dataset  # 3 demos each of reach-v3 and drawer-close-v3, from our collector
    from membot.data.writing import read_membot_meta

    assert main(["info", f"--root={root}"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"dataset local/{root.name} at {root.resolve()}\n")  # named after its folder, not a default
    assert "6 episodes" in out and "observation.state float32(39,)" in out
    rates = read_membot_meta(root)["expert_success_rate"]
    rows = {words[0]: words[1:] for words in map(str.split, out.splitlines()) if words[0] in rates}
    assert {task: int(row[0]) for task, row in rows.items()} == {"reach-v3": 3, "drawer-close-v3": 3}  # episodes
    assert {task: float(row[-1]) for task, row in rows.items()} == {t: round(r, 2) for t, r in rates.items()}
    code, err = membot_cli(["info", f"--root={tmp_path / 'nothing'}"])  # not a dataset: no Hub lookup, one line
    assert code == 2 and err.strip() == (f"membot info: error: no LeRobot dataset at {tmp_path / 'nothing'} (no "
                                         "meta/info.json): name its folder with --root, or a dataset under "
                                         "$HF_LEROBOT_HOME with --repo_id")


ROOT = Path(__file__).resolve().parent.parent
SPECS = sorted((ROOT / "dataset_specs").glob("*.yaml"))


@pytest.mark.parametrize("spec", SPECS, ids=lambda p: p.name)
def test_each_dataset_spec_parses_as_its_command_says_and_matches_its_row_in_the_specs_readme(spec):
    """The specs are configs a user runs as written: a field renamed in the config would make them fail."""
    from membot.cli.main import _parse
    from membot.data.metaworld import CollectMetaWorldConfig
    from membot.protocols import get_protocol

    assert spec.read_text().splitlines()[0] == f"# membot collect metaworld --config_path=dataset_specs/{spec.name}"
    cfg = _parse(CollectMetaWorldConfig, [f"--config_path={spec}"])
    rows = [line for line in (ROOT / "dataset_specs/README.md").read_text().splitlines()
            if line.startswith(f"| `{spec.name}` |")]
    assert len(rows) == 1, f"dataset_specs/README.md has {len(rows)} table rows for {spec.name}"
    _, _, protocol, tasks, episodes, _ = (cell.strip() for cell in rows[0].split("|"))
    assert protocol.split(":")[0] == cfg.protocol
    assert get_protocol(cfg.protocol).demo_episodes > 0 and int(episodes) == cfg.episodes_per_task
    assert tasks == f"{len(cfg.tasks)} MetaWorld MT1 tasks"


def test_no_folder_of_the_repository_can_stand_in_for_hugging_faces_datasets_package():
    """A top-level ``datasets`` folder (even without ``__init__.py``) is a candidate for ``import datasets`` when run
    from the repository root; Hugging Face's own package must be what every command imports."""
    import subprocess
    import sys

    assert not (ROOT / "datasets").exists()
    found = subprocess.run([sys.executable, "-c", "import datasets; print(datasets.__file__)"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.strip()
    assert "site-packages" in found and not found.startswith(str(ROOT / "datasets"))


def test_a_bad_task_name_is_the_only_line_the_installed_command_prints(membot_cli):
    """Libraries' INFO lines (PyOpenGL's on importing MetaWorld) would sit above the error a user has to read."""
    code, stderr = membot_cli(["eval-dropout", "--preset=small", "--tasks=[reach-v9]"], executable=True)
    lines = stderr.splitlines()
    assert code == 2 and len(lines) == 1, stderr
    assert lines[0].startswith("membot eval-dropout: error: unknown MetaWorld task 'reach-v9'")
