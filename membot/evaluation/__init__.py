"""Observation-dropout evaluation: methods, rollouts, sweeps and their reports."""
