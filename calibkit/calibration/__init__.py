"""Calibration: Scaramuzza's linear initialisation, the centre search, and the
robust LM refinement of the OCam model (pipeline.solve), from corners or a session."""

from .pipeline import Calibration, solve

__all__ = ["Calibration", "solve"]
