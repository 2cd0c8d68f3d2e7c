"""Console commands. Each subcommand parses one draccus dataclass, so ``--config_path=FILE`` works too."""
