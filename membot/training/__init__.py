"""Pretraining: in-memory LeRobot windows and the masked BC + reconstruction loop."""
