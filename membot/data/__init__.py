"""Datasets: scripted experts and converted demonstrations written as LeRobot v3.0 datasets."""
