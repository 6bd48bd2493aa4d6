"""Demonstration recording (issue 7): cameras, LeRobot-format dataset writing, replay."""
