"""Scripted experts that act in our envs."""
