"""THE fusion step: sensor frames in, tracks out.

The aircraft, the JSBSim SITL and the fast-time simulator all call ``fusion_step``, so the
code that is optimised is the code that flies (DESIGN.md: one implementation).
"""

from __future__ import annotations

from collections.abc import Sequence

from companion.batch import EgoBatch, SensorFrameBatch
from companion.config import Config
from companion.fusion.detections import frames_to_detections
from companion.fusion.tracker import TrackerState, init_tracker, tracker_step

__all__ = ["TrackerState", "fusion_step", "init_tracker"]


def fusion_step(state: TrackerState, frames: Sequence[SensorFrameBatch], ego: EgoBatch,
                t: float, cfg: Config) -> TrackerState:
    """One step at time ``t`` (s): ``frames_to_detections`` then ``tracker_step``."""
    return tracker_step(state, frames_to_detections(frames, ego, cfg), ego, t, cfg)
