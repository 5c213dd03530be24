"""Simulated subjects and robotic scans: physics first, truth from the model, clearly labelled."""
