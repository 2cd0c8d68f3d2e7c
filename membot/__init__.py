"""MEMBOT: belief-state robot policies that keep working when observations drop out."""

__version__ = "0.1.0"
