"""Real measurement data: EIDORS channel layouts and calibration against a forward model."""

from .calibration import calibrate
from .eidors import eidors_adjacent_slots, from_eidors_layout

__all__ = ["calibrate", "eidors_adjacent_slots", "from_eidors_layout"]
