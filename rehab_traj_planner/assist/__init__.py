"""Assist-as-needed feedforward with trial-to-trial adaptation, and the arm simulation."""
