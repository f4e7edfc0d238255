"""Multi-target tracker over a batch of lanes: detections in, tracks out (math.md §1, (c)).

Per step and lane: predict every track to ``t`` (constant velocity), gate each
(track, detection) pair on its Mahalanobis distance (χ², cfg.fusion.gate_chi2), associate
by greedy nearest neighbour (at most one detection per track and sensor, one track per
detection; ties go to the lowest slot/column, so it is deterministic), combine the
sensors' detections of one track with the weighted filter (``weighted.py``) or apply them
one after another (``fusion_mode: sequential``), Joseph-update, filter the diameter
(Eq. 1), start tentative tracks from detections no track explains, confirm M-of-N and
delete tracks not updated for cfg.fusion.delete_after_s.

Capacity is fixed (K = cfg.fusion.max_tracks slots) so shapes never depend on the data.
Loops run over sensors, slots or association rounds only (each a vector op over lanes);
a loop that ends early only skips rounds that would change no lane, which keeps lane k of
a batch identical to lane k run alone.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from companion.batch import EgoBatch, TrackBatch
from companion.config import Config
from companion.fusion import kalman
from companion.fusion.detections import DetectionBatch
from companion.fusion.diameter import diameter_gain, filter_diameter
from companion.fusion.weighted import (
    differential_weight,
    fuse,
    fusion_coefficients,
    smooth_weight,
)


@dataclass(frozen=True)
class TrackerState:
    """Tracks plus the tracker's own bookkeeping (treat the extra fields as private).

    ``hits`` is the M-of-N history, newest look in bit 0; ``looks`` counts looks since the
    track started (capped at N). ``mem_*`` is the per-track per-sensor memory of the
    weighted filter: the sensor's last relative measurement, its variance and time, and
    its smoothed weight (NaN: none yet).
    """

    tracks: TrackBatch
    t: float  # time of the last step, NaN before the first
    hits: np.ndarray  # (B, K) int64
    looks: np.ndarray  # (B, K) int64
    diameter_known: np.ndarray  # (B, K) bool
    next_id: np.ndarray  # (B,) int64
    mem_z: np.ndarray  # (B, K, S, 2) m, relative to the aircraft
    mem_var: np.ndarray  # (B, K, S) m²
    mem_t: np.ndarray  # (B, K, S) s, NaN = never seen by that sensor
    mem_w: np.ndarray  # (B, K, S)

    @property
    def n_sensors(self) -> int:
        return self.mem_w.shape[2]


def init_tracker(batch: int, cfg: Config, n_sensors: int) -> TrackerState:
    """An empty tracker for ``batch`` lanes, K = cfg.fusion.max_tracks slots each."""
    if batch < 1 or n_sensors < 1:
        raise ValueError(f"need batch >= 1 and n_sensors >= 1, got {batch}, {n_sensors}")
    B, K, S = batch, cfg.fusion.max_tracks, n_sensors
    x, P = kalman.empty_state((B, K))
    x[...] = 0.0
    P[...] = np.eye(4)
    tracks = TrackBatch(x=x, P=P, active=np.zeros((B, K), bool),
                        confirmed=np.zeros((B, K), bool),
                        diameter=np.full((B, K), cfg.fusion.min_diameter_m),
                        track_id=np.full((B, K), -1, np.int64), last_update=np.zeros((B, K)))
    return TrackerState(tracks=tracks, t=float("nan"), hits=np.zeros((B, K), np.int64),
                        looks=np.zeros((B, K), np.int64), diameter_known=np.zeros((B, K), bool),
                        next_id=np.zeros(B, np.int64), mem_z=np.zeros((B, K, S, 2)),
                        mem_var=np.zeros((B, K, S)), mem_t=np.full((B, K, S), np.nan),
                        mem_w=np.full((B, K, S), np.nan))


def _associate(d2: np.ndarray, gated: np.ndarray, sensor: np.ndarray, n_sensors: int,
               n_slots: int) -> np.ndarray:
    """Greedy nearest neighbour per sensor: (B, K, S) detection column or −1."""
    B, K, _ = d2.shape
    assoc = np.full((B, K, n_sensors), -1, np.int64)
    for s in range(n_sensors):
        cols = np.flatnonzero((sensor == s).any(axis=0))
        if cols.size == 0:
            continue
        ok_s = gated[:, :, cols] & (sensor[:, cols] == s)[:, None, :]
        cost = np.where(ok_s, d2[:, :, cols], np.inf).reshape(B, -1)
        ms = cols.size
        for _ in range(min(n_slots, ms)):
            j = np.argmin(cost, axis=1)
            lanes = np.flatnonzero(np.isfinite(cost[np.arange(B), j]))
            if lanes.size == 0:
                break
            k, m = np.divmod(j[lanes], ms)
            assoc[lanes, k, s] = cols[m]
            c3 = cost.reshape(B, K, ms)
            c3[lanes, k, :] = np.inf
            c3[lanes, :, m] = np.inf
    return assoc


def _count_bits(v: np.ndarray) -> np.ndarray:
    return np.bitwise_count(v).astype(np.int64)


def tracker_step(state: TrackerState, det: DetectionBatch, ego: EgoBatch, t: float,
                 cfg: Config) -> TrackerState:
    """Advance the tracker to time ``t`` (s) with this step's detections."""
    f = cfg.fusion
    tr = state.tracks
    B, K = tr.active.shape
    S = state.n_sensors
    if det.valid.shape[0] != B or ego.size != B:
        raise ValueError(f"tracker has {B} lanes, detections {det.valid.shape[0]}, "
                         f"ego {ego.size}")
    t = float(t)
    dt = t - state.t if np.isfinite(state.t) else 0.0
    if not dt >= 0.0:
        raise ValueError(f"time went backwards: step at t={t} after t={state.t}")
    if dt > 0.0:
        x, P = kalman.predict(tr.x, tr.P, kalman.cv_transition(dt),
                              kalman.process_noise(dt, f.sigma_accel_mps2, f.process_noise))
    else:
        x, P = kalman.empty_state((B, K))
        x[...] = tr.x
        P[...] = tr.P
    active = tr.active

    # Only columns holding a detection in some lane take part (LIDAR frames have many).
    cols = np.flatnonzero(det.valid.any(axis=0))
    zc, Rc, vc = det.z[:, cols], det.R[:, cols], det.valid[:, cols]
    sc, Dc = det.sensor_index[:, cols], det.diameter[:, cols]
    Mc = cols.size
    lanes = np.arange(B)

    y, Sg = kalman.innovation(x[:, :, None], P[:, :, None], zc[:, None], Rc[:, None])
    with np.errstate(invalid="ignore", divide="ignore"):
        d2 = kalman.mahalanobis2(y, Sg)
        gated = (d2 <= f.gate_chi2) & active[:, :, None] & vc[:, None, :]
    assoc = _associate(d2, gated, sc, S, K)
    has = assoc >= 0  # (B, K, S)
    pick = np.where(has, assoc, 0)
    bi = lanes[:, None, None]
    z_ks = zc[bi, pick] if Mc else np.zeros((B, K, S, 2))
    R_ks = Rc[bi, pick] if Mc else np.broadcast_to(np.eye(2), (B, K, S, 2, 2))
    D_ks = np.where(has, Dc[bi, pick], np.nan) if Mc else np.full((B, K, S), np.nan)
    z_rel = z_ks - ego.pos[:, None, None, :]
    var_ks = 0.5 * (R_ks[..., 0, 0] + R_ks[..., 1, 1])

    gain = diameter_gain(f.diameter_p, f.diameter_n)
    diam, known = tr.diameter, state.diameter_known
    mem_w = state.mem_w.copy()
    if f.fusion_mode == "weighted":
        dt_s = t - state.mem_t
        with np.errstate(invalid="ignore"):
            judge = has & (dt_s > 0.0)
            v_rel = x[..., (1, 3)] - ego.vel[:, None, :]
            w = differential_weight(z_rel - state.mem_z, v_rel[:, :, None, :],
                                    np.where(judge, dt_s, 0.0), var_ks, state.mem_var,
                                    f.reference_sigma_mps)
        mem_w = np.where(judge, smooth_weight(state.mem_w, w, f.weight_smoothing), mem_w)
        a = fusion_coefficients(mem_w, has, f.weight_tau)
        zf, Rf, Df = fuse(z_ks, R_ks, D_ks, a)
        updated = has.any(axis=2)
        x, P = kalman.update(x, P, zf, np.where(updated[..., None, None], Rf, np.eye(2)),
                             updated)
        diam, known = filter_diameter(diam, known, np.where(updated, Df, np.nan), gain)
    else:
        for s in range(S):
            x, P = kalman.update(x, P, z_ks[:, :, s], R_ks[:, :, s], has[:, :, s])
            diam, known = filter_diameter(diam, known, D_ks[:, :, s], gain)
        updated = has.any(axis=2)
    mem_z = np.where(has[..., None], z_rel, state.mem_z)
    mem_var = np.where(has, var_ks, state.mem_var)
    mem_t = np.where(has, t, state.mem_t)
    last_update = np.where(updated, t, tr.last_update)

    # M-of-N over the lane's looks, then deletion.
    looked = np.ones(B, bool) if det.looked is None else np.asarray(det.looked, bool)
    window = (1 << f.confirm_n) - 1
    hits = np.where(looked[:, None], ((state.hits << 1) | updated) & window, state.hits)
    looks = np.where(looked[:, None], np.minimum(state.looks + 1, f.confirm_n), state.looks)
    count = _count_bits(hits)
    confirmed = tr.confirmed | (active & (count >= f.confirm_m))
    stale = (t - last_update) > f.delete_after_s
    failed = ~confirmed & (looks >= f.confirm_n) & (count < f.confirm_m)
    dropped = active & (stale | failed)
    active = active & ~dropped
    confirmed &= active
    track_id = np.where(active, tr.track_id, -1)
    if dropped.any():
        gone = np.nonzero(dropped)
        x[gone] = 0.0
        P[gone] = np.eye(4)

    # New tentative tracks from detections that no existing track's gate explains.
    assigned = np.zeros((B, Mc), bool)
    assigned[np.broadcast_to(bi, has.shape)[has], assoc[has]] = True
    cand = vc & ~assigned & ~gated.any(axis=1)
    next_id = state.next_id.copy()
    hits, looks, diam, known = hits.copy(), looks.copy(), diam.copy(), known.copy()
    last_update = last_update.copy()
    for _ in range(K):
        new = np.flatnonzero(cand.any(axis=1) & ~active.all(axis=1))
        if new.size == 0:
            break
        m = np.argmax(cand[new], axis=1)
        k = np.argmin(active[new], axis=1)
        zn, Rn = zc[new, m], Rc[new, m]
        x[new, k] = 0.0
        x[new, k, 0], x[new, k, 2] = zn[:, 0], zn[:, 1]
        P0 = np.zeros((new.size, 4, 4))
        P0[:, 0, 0], P0[:, 0, 2], P0[:, 2, 0], P0[:, 2, 2] = (Rn[:, 0, 0], Rn[:, 0, 1],
                                                              Rn[:, 1, 0], Rn[:, 1, 1])
        P0[:, 1, 1] = P0[:, 3, 3] = f.max_obstacle_speed_mps ** 2
        P[new, k] = P0
        active[new, k] = True
        confirmed[new, k] = f.confirm_m <= 1
        track_id[new, k] = next_id[new]
        next_id[new] += 1
        last_update[new, k] = t
        hits[new, k] = 1
        looks[new, k] = 1
        dn = Dc[new, m]
        known[new, k] = np.isfinite(dn)
        diam[new, k] = np.where(np.isfinite(dn), dn, f.min_diameter_m)
        sn = sc[new, m]
        mem_w[new, k] = np.nan
        mem_t[new, k] = np.nan
        mem_t[new, k, sn] = t
        mem_z[new, k, sn] = zn - ego.pos[new]
        mem_var[new, k, sn] = 0.5 * (Rn[:, 0, 0] + Rn[:, 1, 1])
        cand[new, m] = False
        # One obstacle seen by several sensors in the same step starts one track.
        yn = zc[new] - zn[:, None, :]
        with np.errstate(invalid="ignore", divide="ignore"):
            near = kalman.mahalanobis2(yn, Rc[new] + Rn[:, None]) <= f.gate_chi2
        cand[new] &= ~near

    diam = np.where(active, diam, f.min_diameter_m)
    tracks = TrackBatch(x=x, P=P, active=active, confirmed=confirmed, diameter=diam,
                        track_id=track_id, last_update=last_update)
    return replace(state, tracks=tracks, t=t, hits=hits, looks=looks,
                   diameter_known=known & active, next_id=next_id, mem_z=mem_z,
                   mem_var=mem_var, mem_t=mem_t, mem_w=mem_w)
