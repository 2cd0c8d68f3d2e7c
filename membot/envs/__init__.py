"""Simulator environments: MetaWorld MT1 state envs (robosuite envs arrive with the robomimic work)."""
