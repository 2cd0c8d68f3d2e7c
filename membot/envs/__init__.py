"""Simulator environments: MetaWorld MT1 state envs and robosuite envs rebuilt from robomimic ``env_args``.

Per-episode settings go through ``reset(options=...)``: ``episode_index``, ``dropout`` and ``mask_seed``
(``ObservationDropout``), ``position_seed`` (MetaWorld), ``placement_seed_base`` (robosuite).
"""
