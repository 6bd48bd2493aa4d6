"""Demonstration recording: LeRobotDataset v3.0 datasets written and read on local disk."""
