"""Every `membot` command answers --help with its options (help text comes from the configs' comments)."""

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
