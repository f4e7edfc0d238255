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
    differential_weight_planes,
    fuse_planes,
    sensor_coefficients,
    smooth_weight,
)
from companion.rowwise import any_k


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
                        next_id=np.zeros(B, np.int64),
                        mem_z=_lane_major(np.zeros((2, S, B, K))),
                        mem_var=_lane_major(np.zeros((S, B, K))),
                        mem_t=_lane_major(np.full((S, B, K), np.nan)),
                        mem_w=_lane_major(np.full((S, B, K), np.nan)))


def _lane_major(a: np.ndarray) -> np.ndarray:
    """The documented (B, K, S[, 2]) view of sensor-major memory (S, B, K) or (2, S, B, K)."""
    return a.transpose(1, 2, 0) if a.ndim == 3 else a.transpose(2, 3, 1, 0)


def _sensor_major(a: np.ndarray) -> np.ndarray:
    """(S, B, K) or (2, S, B, K) view of a (B, K, S[, 2]) array: the inverse of _lane_major."""
    return a.transpose(2, 0, 1) if a.ndim == 3 else a.transpose(3, 2, 0, 1)


def _greedy_rounds(cost: np.ndarray) -> np.ndarray:
    """Greedy nearest neighbour on a dense cost (n, K, m), inf = not allowed: (n, K) column
    or −1. Each round takes every lane's smallest cost left (argmin: ties to the lowest
    slot, then column) and strikes its row and column. Only run on the few contested lanes.
    """
    n, K, m = cost.shape
    out = np.full((n, K), -1, np.int64)
    flat = cost.reshape(n, K * m)
    for _ in range(min(K, m)):
        j = np.argmin(flat, axis=1)
        lanes = np.flatnonzero(np.isfinite(flat[np.arange(n), j]))
        if lanes.size == 0:
            break
        k, c = np.divmod(j[lanes], m)
        out[lanes, k] = c
        cost[lanes, k, :] = np.inf
        cost[lanes, :, c] = np.inf
    return out


@dataclass(frozen=True)
class _Gated:
    """The gated (slot, column, lane) pairs as flat lists, with their d² (few per lane)."""

    k: np.ndarray
    i: np.ndarray
    b: np.ndarray
    d2: np.ndarray


def _gate(X: np.ndarray, P: np.ndarray, active: np.ndarray, planes: list[np.ndarray],
          valid: np.ndarray, chi2: float) -> _Gated:
    """Every (active slot, valid column, lane) pair with Mahalanobis d² ≤ χ².

    A Mahalanobis distance is at least each axis' own normalised square, d² ≥ y_a²/S_aa,
    so all K·M·B pairs are first screened with that per-axis test (a few cheap flat ops,
    with a 1e-9 relative margin so rounding can never screen out a gated pair), and the
    exact d² is computed only on the pairs left. Inactive slots and invalid columns get a
    −inf threshold, which folds the masks into the same comparison.
    """
    B, K = active.shape
    margin = chi2 * (1.0 + 1e-9)
    z0, z1, r00, r01, r10, r11 = planes[:6]

    def slot(a):  # (B, K) plane -> contiguous (K, 1, B): strided broadcasts are ~3x slower
        return np.ascontiguousarray(a.T)[:, None, :]

    y = np.empty((K, *valid.shape))  # one (K, M, B) scratch for both axes
    near = np.empty(y.shape, bool)
    inside = np.empty(y.shape, bool)
    for axis, (x, p, z, r) in enumerate(((X[0], P[0, 0], z0, r00), (X[2], P[2, 2], z1, r11))):
        np.subtract(z, slot(x), out=y)
        np.multiply(y, y, out=y)
        np.subtract(y, np.where(valid, margin * r, -np.inf), out=y)
        np.less_equal(y, slot(np.where(active, margin * p, -np.inf)), out=inside if axis else near)
    near &= inside
    # 1-D flatnonzero + divmod: np.nonzero on a 3-D mask is several times slower.
    kM, b = np.divmod(np.flatnonzero(near), B)
    k, i = np.divmod(kM, valid.shape[0])
    bk, ib = b * K + k, i * B + b

    def at_slot(a):
        return np.ascontiguousarray(a).ravel().take(bk)

    def at_col(a):
        return a.ravel().take(ib)

    with np.errstate(invalid="ignore", divide="ignore"):
        d2 = kalman.mahalanobis2_planes(
            at_col(z0) - at_slot(X[0]), at_col(z1) - at_slot(X[2]),
            at_slot(P[0, 0]) + at_col(r00), at_slot(P[0, 2]) + at_col(r01),
            at_slot(P[2, 0]) + at_col(r10), at_slot(P[2, 2]) + at_col(r11))
        keep = np.flatnonzero(d2 <= chi2)
    return _Gated(k[keep], i[keep], b[keep], d2[keep])


def _associate(g: _Gated, sensor: np.ndarray, n_sensors: int, K: int) -> np.ndarray:
    """Greedy nearest neighbour per sensor on the gated pairs: (S, K, B) column or −1.

    Gates are tight, so most lanes have no slot with two gated detections of one sensor
    and no detection in two slots' gates; greedy then takes every gated pair, which is done
    directly on the lists. Only the (sensor, lane) problems with a contested slot or column
    run the rounds of ``_greedy_rounds`` on a small dense cost.
    """
    M, B = sensor.shape
    assoc = np.full((n_sensors, K, B), -1, np.int64)
    s = sensor.ravel().take(g.i * B + g.b)
    ok = (s >= 0) & (s < n_sensors)
    k, i, b, d2, s = g.k[ok], g.i[ok], g.b[ok], g.d2[ok], s[ok]
    rows, cols = (s * K + k) * B + b, i * B + b
    contested = ((np.bincount(rows, minlength=n_sensors * K * B)[rows] > 1)
                 | (np.bincount(cols, minlength=M * B)[cols] > 1))
    lane_of = s * B + b  # one greedy problem per (sensor, lane)
    clash = np.zeros(n_sensors * B, bool)
    clash[lane_of[contested]] = True
    easy = ~clash[lane_of]
    assoc.ravel()[rows[easy]] = i[easy]  # rows is the flat (s, k, b) index
    hard = np.flatnonzero(clash)
    if hard.size:
        # One small dense problem per contested (sensor, lane), columns in the global
        # order (other sensors' columns stay inf there, which leaves the ties unchanged).
        problem = np.full(n_sensors * B, -1, np.int64)
        problem[hard] = np.arange(hard.size)
        tough = ~easy
        cost = np.full((hard.size, K, M), np.inf)
        cost[problem[lane_of[tough]], k[tough], i[tough]] = d2[tough]
        hs, hb = np.divmod(hard, B)
        assoc[hs[:, None], np.arange(K), hb[:, None]] = _greedy_rounds(cost)
    return assoc


def _count_bits(v: np.ndarray) -> np.ndarray:
    return np.bitwise_count(v).astype(np.int64)


#: Rows of the tracker's stacked detection planes.
_PLANES = ("z0", "z1", "r00", "r01", "r10", "r11", "diameter")
_FILLER = (0.0, 0.0, 1.0, 0.0, 0.0, 1.0, np.nan)


def _detection_planes(det: DetectionBatch):
    """The 7 (Mc, B) planes of z, R, diameter plus valid, sensor (Mc, B), for the Mc columns
    that hold a detection in some lane (LIDAR frames have many empty ones).

    Column-major with the lanes last, so slices and reductions over slots and columns are
    flat vector ops; for plane-major input (``frames_to_detections``) these are views.
    """
    valid, sensor = det.valid.T, det.sensor_index.T
    cols = np.flatnonzero(valid.any(axis=1))
    B = valid.shape[1]
    if cols.size == 0:  # one filler column keeps the shapes uniform; nothing is valid
        planes = [np.full((1, B), v) for v in _FILLER]
        return planes, np.zeros((1, B), bool), np.full((1, B), -1, np.int64)
    planes = [det.z[..., 0].T, det.z[..., 1].T, det.R[..., 0, 0].T, det.R[..., 0, 1].T,
              det.R[..., 1, 0].T, det.R[..., 1, 1].T, det.diameter.T]
    if cols.size < valid.shape[0]:
        planes, valid, sensor = [p[cols] for p in planes], valid[cols], sensor[cols]
    return [np.ascontiguousarray(p) for p in planes], valid, sensor


def _scatter(values: np.ndarray, bk: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(7, B, K) planes holding ``values`` (7, m) at flat slots ``bk``, finite filler
    (z = 0, R = I, no size) elsewhere."""
    out = np.empty((len(_PLANES), shape[0] * shape[1]))
    out[...] = np.array(_FILLER)[:, None]
    out[:, bk] = values
    return out.reshape(len(_PLANES), *shape)


def _weighted_fusion(planes: list[np.ndarray], src: np.ndarray, meas: np.ndarray,
                     e_s: np.ndarray, e_bk: np.ndarray, count: np.ndarray, wbar: np.ndarray,
                     tau: float) -> np.ndarray:
    """Fused (z0, z1, R00, R01, R10, R11, D) (7, B, K) of the associated measurements
    ``meas`` (7, entries) of sensor ``e_s`` at flat slot ``e_bk`` (taken from ``planes`` at
    ``src``), by the weighted filter (weighted.py) with smoothed weights ``wbar`` (S, B, K);
    ``count`` (B·K) entries per slot. Slots without an entry get finite filler, no size.

    A track seen by one sensor gets coefficient 1 for it, and the fused values are that
    sensor's values exactly (1·z + 0·z' = z), so they are taken directly; the weights are
    only evaluated for the few tracks that several sensors saw this step.
    """
    S, B, K = wbar.shape
    single = count[e_bk] == 1
    pick = np.zeros(B * K, np.int64)  # column 0 (finite) where no single entry
    pick[e_bk[single]] = src[single]
    fused = np.empty((len(_PLANES), B * K))
    for p, out in zip(planes, fused, strict=True):
        p.ravel().take(pick, out=out)
    np.copyto(fused[6], np.nan, where=count == 0)
    many = np.flatnonzero(count > 1)
    if many.size:
        where = np.full(B * K, -1, np.int64)
        where[many] = np.arange(many.size)
        group = ~single
        col = where[e_bk[group]]
        sub = np.empty((len(_PLANES), S, many.size))
        sub[...] = np.array(_FILLER)[:, None, None]
        sub[:, e_s[group], col] = meas[:, group]
        present = np.zeros((S, many.size), bool)
        present[e_s[group], col] = True
        a = sensor_coefficients(wbar.reshape(S, B * K)[:, many], present, tau)
        fused[:, many] = fuse_planes(*sub, a)
    return fused.reshape(len(_PLANES), B, K)


def tracker_step(state: TrackerState, det: DetectionBatch, ego: EgoBatch, t: float,
                 cfg: Config) -> TrackerState:
    """Advance the tracker to time ``t`` (s) with this step's detections.

    Works on element planes throughout (x, P as (4, B, K) / (4, 4, B, K) stacks, the
    per-sensor memory as (S, B, K)), so every step is a flat vector op over lanes instead
    of small-matrix products or short-axis reductions. What is sparse (the gated pairs,
    the associated (sensor, slot) entries) is handled as flat lists. Each shortcut is held
    to the plain rule by tests/test_fusion_fastpaths.py.
    """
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
    X, P = kalman.as_planes(tr.x, tr.P)
    if dt > 0.0:
        X, P = kalman.predict_planes(X, P, kalman.cv_transition(dt),
                                     kalman.process_noise(dt, f.sigma_accel_mps2,
                                                          f.process_noise))
    active = tr.active

    planes, vc, sc = _detection_planes(det)
    Mc = vc.shape[0]
    gated = _gate(X, P, active, planes, vc, f.gate_chi2)
    assoc = _associate(gated, sc, S, K)  # (S, K, B)
    has_kb = assoc >= 0
    has = np.ascontiguousarray(has_kb.transpose(0, 2, 1))  # (S, B, K)
    n = B * K
    # The associated (sensor, lane, slot) entries as flat lists: few (about one per track),
    # so the per-sensor memory and the weights are worked on these, not on (S, B, K).
    e = np.flatnonzero(has)
    e_s, e_bk = np.divmod(e, n)
    e_b = e_bk // K
    src = assoc[e_s, e_bk - e_b * K, e_b] * B + e_b
    meas = np.empty((len(_PLANES), e.size))
    for p, out in zip(planes, meas, strict=True):
        p.ravel().take(src, out=out)
    z_rel = np.stack([meas[0] - ego.pos[e_b, 0], meas[1] - ego.pos[e_b, 1]])
    var_e = 0.5 * (meas[2] + meas[5])
    mem_z, mem_var = _sensor_major(state.mem_z), _sensor_major(state.mem_var)
    mem_t, mem_w = _sensor_major(state.mem_t), _sensor_major(state.mem_w)
    count = np.bincount(e_bk, minlength=n)
    updated = (count > 0).reshape(B, K)

    gain = diameter_gain(f.diameter_p, f.diameter_n)
    diam, known = tr.diameter, state.diameter_known
    mem_w = np.array(mem_w)  # sensor-major copy, updated in place below
    if f.fusion_mode == "weighted":
        with np.errstate(invalid="ignore"):
            dt_e = t - mem_t.ravel().take(e)
            j = np.flatnonzero(dt_e > 0.0)  # entries this sensor has seen before
        je, jbk, jb = e[j], e_bk[j], e_b[j]
        vel = ego.vel
        old_z = mem_z.reshape(2, S * n)
        w = differential_weight_planes(z_rel[0, j] - old_z[0].take(je),
                                       z_rel[1, j] - old_z[1].take(je),
                                       X[1].ravel().take(jbk) - vel[jb, 0],
                                       X[3].ravel().take(jbk) - vel[jb, 1], dt_e[j], var_e[j],
                                       mem_var.ravel().take(je), f.reference_sigma_mps)
        flat_w = mem_w.reshape(S * n)
        flat_w[je] = smooth_weight(flat_w[je], w, f.weight_smoothing)
        zf0, zf1, rf00, rf01, rf10, rf11, Df = _weighted_fusion(planes, src, meas, e_s, e_bk,
                                                                count, mem_w, f.weight_tau)
        X, P = kalman.update_planes(X, P, zf0, zf1, rf00, rf01, rf10, rf11, updated)
        diam, known = filter_diameter(diam, known, Df, gain)
    else:
        for s in range(S):
            mine = e_s == s
            z0, z1, r00, r01, r10, r11, D_s = _scatter(meas[:, mine], e_bk[mine], (B, K))
            X, P = kalman.update_planes(X, P, z0, z1, r00, r01, r10, r11, has[s])
            diam, known = filter_diameter(diam, known, D_s, gain)
    mem_z = np.array(mem_z)
    mem_z.reshape(2, S * n)[:, e] = z_rel
    mem_var = np.array(mem_var)
    mem_var.reshape(S * n)[e] = var_e
    mem_t = np.array(mem_t)
    mem_t.reshape(S * n)[e] = t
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
        X[:, dropped] = 0.0
        P[:, :, dropped] = np.eye(4)[:, :, None]

    # New tentative tracks from detections that no existing track's gate explains.
    assigned = np.zeros((Mc, B), bool)
    assigned.ravel()[src] = True
    cand = vc & ~assigned
    cand[gated.i, gated.b] = False  # inside some track's gate
    next_id = state.next_id.copy()
    for _ in range(K):
        new = np.flatnonzero(cand.any(axis=0) & any_k(~active))
        if new.size == 0:
            break
        m = np.argmax(cand[:, new], axis=0)
        k = np.argmin(active[new], axis=1)
        zn0, zn1, rn00, rn01, rn10, rn11, dn = (p[m, new] for p in planes)
        X[:, new, k] = 0.0
        X[0, new, k], X[2, new, k] = zn0, zn1
        P[:, :, new, k] = 0.0
        P[0, 0, new, k], P[0, 2, new, k], P[2, 0, new, k], P[2, 2, new, k] = rn00, rn01, rn10, rn11
        P[1, 1, new, k] = P[3, 3, new, k] = f.max_obstacle_speed_mps ** 2
        active[new, k] = True
        confirmed[new, k] = f.confirm_m <= 1
        track_id[new, k] = next_id[new]
        next_id[new] += 1
        last_update[new, k] = t
        hits[new, k] = 1
        looks[new, k] = 1
        known[new, k] = np.isfinite(dn)
        diam[new, k] = np.where(np.isfinite(dn), dn, f.min_diameter_m)
        sn = sc[m, new]
        mem_w[:, new, k] = np.nan
        mem_t[:, new, k] = np.nan
        mem_t[sn, new, k] = t
        mem_z[:, sn, new, k] = zn0 - ego.pos[new, 0], zn1 - ego.pos[new, 1]
        mem_var[sn, new, k] = 0.5 * (rn00 + rn11)
        cand[m, new] = False
        # One obstacle seen by several sensors in the same step starts one track.
        zc = [p[:, new] for p in planes]
        with np.errstate(invalid="ignore", divide="ignore"):
            near = kalman.mahalanobis2_planes(zc[0] - zn0, zc[1] - zn1, zc[2] + rn00,
                                              zc[3] + rn01, zc[4] + rn10,
                                              zc[5] + rn11) <= f.gate_chi2
        cand[:, new] &= ~near

    diam = np.where(active, diam, f.min_diameter_m)
    x, P = kalman.from_planes(X, P)
    tracks = TrackBatch(x=x, P=P, active=active, confirmed=confirmed, diameter=diam,
                        track_id=track_id, last_update=last_update)
    return replace(state, tracks=tracks, t=t, hits=hits, looks=looks,
                   diameter_known=known & active, next_id=next_id,
                   mem_z=_lane_major(mem_z), mem_var=_lane_major(mem_var),
                   mem_t=_lane_major(mem_t), mem_w=_lane_major(mem_w))
