"""THE fusion step: sensor frames in, tracks out.

The aircraft, the JSBSim SITL and the fast-time simulator all call ``fusion_step``, so the
code that is optimised is the code that flies (docs/architecture.md: one implementation).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from companion.batch import EgoBatch, SensorFrameBatch
from companion.config import Config
from companion.fusion.detections import frames_to_detections
from companion.fusion.tracker import TrackerState, init_tracker, tracker_predict, tracker_step

__all__ = ["TrackerState", "fusion_step", "init_tracker"]


def fusion_step(state: TrackerState, frames: Sequence[SensorFrameBatch], ego: EgoBatch,
                t: float, cfg: Config) -> TrackerState:
    """One step at time ``t`` (s): ``frames_to_detections`` then ``tracker_step``.

    Frames stamped with their measurement time (``SensorFrameBatch.t``: the aircraft's
    drivers) are fused at that time, not at the later step: the tracker steps to the latest
    fresh stamp (clamped to ``[state.t, t]``) with the own-ship moved back along its
    velocity, then predicts on to ``t`` with no look (``tracker_predict``). Unstamped
    frames (the simulators) take the step's time, as before.
    """
    t_meas = _measured_at(frames, state.t, t)
    if t_meas is None:
        return tracker_step(state, frames_to_detections(frames, ego, cfg), ego, t, cfg)
    then = EgoBatch(pos=ego.pos - ego.vel * (t - t_meas), heading=ego.heading, speed=ego.speed)
    state = tracker_step(state, frames_to_detections(frames, then, cfg), then, t_meas, cfg)
    return tracker_predict(state, t, cfg)


def _measured_at(frames: Sequence[SensorFrameBatch], t_state: float, t: float) -> float | None:
    """The latest measurement time among fresh stamped frames, if earlier than ``t``."""
    stamps = [f.t for f in frames if f.t is not None and bool(np.any(f.fresh))]
    if not stamps:
        return None
    t_meas = min(max(stamps), t)
    if np.isfinite(t_state):
        t_meas = max(t_meas, t_state)
    return t_meas if t_meas < t else None
