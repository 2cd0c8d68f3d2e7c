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
