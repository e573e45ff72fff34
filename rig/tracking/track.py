"""Marker identity from frame to frame: prediction plus optimal assignment.

Each labelled marker is predicted into the new frame (constant velocity while it is seen;
while it is lost, its last position moved by the mean displacement of its layout
neighbours since it was lost, so a marker hidden during a head turn is looked for where the
face has taken it). Predictions and detections are matched by minimum total distance
(``scipy.optimize.linear_sum_assignment``) inside a gate; lost markers are found again with a
wider gate and a small penalty so a tracked marker always wins a contested detection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import linear_sum_assignment

_FORBIDDEN = 1e9


@dataclass
class TrackParams:
    """Tracker settings (pixels; time in seconds).

    Attributes
    ----------
    gate_px : float
        Largest distance between a tracked marker's prediction and its detection.
    reacquire_gate_px : float
        Same for a marker that is currently lost.
    reacquire_penalty_px : float
        Added to a lost marker's costs so tracked markers take priority.
    rescue_gate_px : float
        Second pass: lost markers and the detections no marker took are matched within
        this wider gate (after a gap in the stream a lost lip marker may be far from where
        it was, yet it is the only candidate for the blob nobody claimed).
    n_neighbours : int
        Layout neighbours whose motion carries a lost marker's prediction.
    velocity_smoothing : float
        Weight of the newest velocity estimate (0..1).
    max_speed_px_s : float
        Velocity estimates are clipped to this speed (guards against a bad match).
    max_extrapolate_s : float
        Constant-velocity prediction stops this far ahead (after a gap of many frames the
        last position is a better guess than a long extrapolation).
    """

    gate_px: float = 5.0
    reacquire_gate_px: float = 12.0
    reacquire_penalty_px: float = 2.0
    rescue_gate_px: float = 30.0
    n_neighbours: int = 4
    velocity_smoothing: float = 0.6
    max_speed_px_s: float = 3000.0
    max_extrapolate_s: float = 0.02


@dataclass
class TrackUpdate:
    """Result of one frame.

    Attributes
    ----------
    xy : (n_markers, 2) float32
        Marker positions in px, NaN where the marker was not seen in this frame.
    detection_index : (n_markers,) int64
        Index into the frame's detections, -1 where not seen.
    found : (n_markers,) bool
        Markers seen now that were lost in the previous frame.
    lost : (n_markers,) bool
        Markers seen in the previous frame and not now.
    n_unmatched : int
        Detections assigned to no marker (spurious blobs, unlabelled dots).
    """

    xy: np.ndarray
    detection_index: np.ndarray
    found: np.ndarray
    lost: np.ndarray
    n_unmatched: int


class MarkerTracker:
    """Keeps the identity of a labelled marker layout over frames.

    Parameters
    ----------
    initial_xy : (n_markers, 2)
        Labelled positions in the reference frame (NaN = not seen there; such a marker is
        lost until a detection appears near its layout prediction).
    initial_ns : int
        Host time of the reference frame.
    params : TrackParams, optional
    layout_xy : (n_markers, 2), optional
        Layout positions used to choose neighbours (defaults to ``initial_xy``; pass the
        projected template when some markers were not seen in the reference frame).
    """

    def __init__(
        self, initial_xy, initial_ns: int, params: TrackParams | None = None, layout_xy=None
    ):
        self.params = params or TrackParams()
        pos = np.array(initial_xy, dtype=np.float64)
        self.n = len(pos)
        layout = pos if layout_xy is None else np.asarray(layout_xy, dtype=np.float64)
        if np.isnan(layout).any():
            raise ValueError("layout_xy must be complete when initial_xy has unseen markers")
        self.pos = np.where(np.isnan(pos), layout, pos)
        self.vel = np.zeros((self.n, 2))
        self.seen = ~np.isnan(pos).any(axis=1)
        self.last_ns = int(initial_ns)
        d = np.linalg.norm(layout[:, None] - layout[None], axis=2)
        np.fill_diagonal(d, np.inf)
        k = min(self.params.n_neighbours, self.n - 1)
        nb = np.argsort(d, axis=1)[:, :k] if k > 0 else np.zeros((self.n, 0), np.int64)
        self.neighbours = np.ascontiguousarray(nb, dtype=np.int64)
        # where each lost marker's neighbours were when it was lost
        self.neigh_at_loss = np.full((self.n, max(k, 0), 2), np.nan)
        self.pos_at_loss = self.pos.copy()
        self.neigh_at_loss[~self.seen] = self.pos[self.neighbours[~self.seen]]

    def predict(self, host_ns: int) -> np.ndarray:
        """Predicted ``(n_markers, 2)`` positions at ``host_ns``."""
        dt = float(min((host_ns - self.last_ns) * 1e-9, self.params.max_extrapolate_s))
        return _predict(
            self.pos, self.vel, self.seen, self.neighbours, self.pos_at_loss, self.neigh_at_loss, dt
        )

    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the markers' current positions, px."""
        return _bounds(self.pos)

    @property
    def n_seen(self) -> int:
        return int(np.count_nonzero(self.seen))

    def update(self, detections_xy, host_ns: int) -> TrackUpdate:
        """Assign one frame's detections ``(n_det, 2)`` px to the markers."""
        p = self.params
        det = np.ascontiguousarray(detections_xy, dtype=np.float64).reshape(-1, 2)
        pred = self.predict(host_ns)
        idx = np.full(self.n, -1, dtype=np.int64)
        if len(det):
            gates = float(p.gate_px), float(p.reacquire_gate_px), float(p.reacquire_penalty_px)
            dist, cost = _costs(pred, det, self.seen, *gates)
            rows, cols = linear_sum_assignment(cost)
            lost_m, free = _take_matches(idx, rows, cols, cost, len(det))
            if len(lost_m) and len(free):
                d2 = _rescue_costs(dist, lost_m, free, float(p.rescue_gate_px))
                r2, c2 = linear_sum_assignment(d2)
                _take_rescues(idx, lost_m, free, r2, c2, d2, float(p.rescue_gate_px))
        dt = float(max((host_ns - self.last_ns) * 1e-9, 1e-6))
        xy, found, lost, n_matched = _advance(
            self.pos,
            self.vel,
            self.seen,
            self.neighbours,
            self.pos_at_loss,
            self.neigh_at_loss,
            det,
            idx,
            dt,
            float(p.velocity_smoothing),
            float(p.max_speed_px_s),
        )
        self.last_ns = int(host_ns)
        return TrackUpdate(xy, idx, found, lost, int(len(det) - n_matched))


# The tracker's per-frame steps as compiled loops over the markers: the arithmetic of each
# element is the same as the vectorised NumPy it replaced (the same operations in the same
# order, no fused multiply-adds), so the positions agree bit for bit.


@njit(cache=True)
def _bounds(pos):
    """Smallest and largest x and y of ``(n, 2)`` positions."""
    x0, y0 = x1, y1 = pos[0, 0], pos[0, 1]
    for i in range(1, pos.shape[0]):
        x0, x1 = min(x0, pos[i, 0]), max(x1, pos[i, 0])
        y0, y1 = min(y0, pos[i, 1]), max(y1, pos[i, 1])
    return x0, y0, x1, y1


@njit(cache=True)
def _predict(pos, vel, seen, neighbours, pos_at_loss, neigh_at_loss, dt):
    """Predicted positions: constant velocity for seen markers; a lost marker's position at
    its loss moved by the mean displacement of its seen neighbours since then."""
    n, k = neighbours.shape
    pred = np.empty((n, 2))
    for i in range(n):
        pred[i, 0] = pos[i, 0] + vel[i, 0] * dt
        pred[i, 1] = pos[i, 1] + vel[i, 1] * dt
        if seen[i] or k == 0:
            continue
        sx = sy = 0.0
        count = 0
        for a in range(k):
            j = neighbours[i, a]
            mx = pos[j, 0] - neigh_at_loss[i, a, 0]
            my = pos[j, 1] - neigh_at_loss[i, a, 1]
            if not (seen[j] and np.isfinite(mx) and np.isfinite(my)):
                mx = my = 0.0
            else:
                count += 1
            if a == 0:  # summed from the first term, as NumPy's reduction
                sx, sy = mx, my
            else:
                sx += mx
                sy += my
        pred[i, 0] = pos_at_loss[i, 0] + sx / max(count, 1)
        pred[i, 1] = pos_at_loss[i, 1] + sy / max(count, 1)
    return pred


@njit(cache=True)
def _costs(pred, det, seen, gate, reacquire_gate, reacquire_penalty):
    """``(n_markers, n_det)`` distances, and the assignment costs: the distance (plus the
    penalty for a lost marker) inside the gate, ``_FORBIDDEN`` outside."""
    n, n_det = pred.shape[0], det.shape[0]
    dist = np.empty((n, n_det))
    cost = np.empty((n, n_det))
    for i in range(n):
        g = gate if seen[i] else reacquire_gate
        pen = 0.0 if seen[i] else reacquire_penalty
        for j in range(n_det):
            dx = pred[i, 0] - det[j, 0]
            dy = pred[i, 1] - det[j, 1]
            d = np.sqrt(dx * dx + dy * dy)
            dist[i, j] = d
            cost[i, j] = d + pen if d <= g else _FORBIDDEN
    return dist, cost


@njit(cache=True)
def _take_matches(idx, rows, cols, cost, n_det):
    """Write the assignment's matches inside the gate into ``idx``; return the markers left
    without a detection and the detections left without a marker (ascending)."""
    taken = np.zeros(n_det, np.bool_)
    for a in range(rows.shape[0]):
        if cost[rows[a], cols[a]] < _FORBIDDEN:
            idx[rows[a]] = cols[a]
            taken[cols[a]] = True
    return np.flatnonzero(idx < 0), np.flatnonzero(~taken)


@njit(cache=True)
def _rescue_costs(dist, lost_m, free, rescue_gate):
    """Distances of the unmatched markers to the unclaimed detections inside the rescue
    gate, ``_FORBIDDEN`` outside."""
    d2 = np.empty((lost_m.shape[0], free.shape[0]))
    for a in range(lost_m.shape[0]):
        for b in range(free.shape[0]):
            d = dist[lost_m[a], free[b]]
            d2[a, b] = d if d <= rescue_gate else _FORBIDDEN
    return d2


@njit(cache=True)
def _take_rescues(idx, lost_m, free, rows, cols, d2, rescue_gate):
    """Write the rescue assignment's matches inside the gate into ``idx``."""
    for a in range(rows.shape[0]):
        if d2[rows[a], cols[a]] <= rescue_gate:
            idx[lost_m[rows[a]]] = free[cols[a]]


@njit(cache=True)
def _advance(
    pos, vel, seen, neighbours, pos_at_loss, neigh_at_loss, det, idx, dt, smoothing, max_speed
):
    """Take the frame's matches ``idx`` into the state arrays (in place): positions,
    velocities from consecutive sightings (clipped to ``max_speed``, smoothed), where lost
    markers and their neighbours were at the loss, and ``seen``.

    Returns
    -------
    xy : (n, 2) float32
        The markers seen now, NaN elsewhere.
    found, lost : (n,) bool
    n_matched : int
    """
    n, k = neighbours.shape
    xy = np.full((n, 2), np.nan, np.float32)
    found = np.zeros(n, np.bool_)
    lost = np.zeros(n, np.bool_)
    # positions at the moment of loss (neighbours' from before this frame's update), for
    # neighbour-carried prediction
    for i in range(n):
        if seen[i] and idx[i] < 0:
            lost[i] = True
            pos_at_loss[i, 0], pos_at_loss[i, 1] = pos[i, 0], pos[i, 1]
            for a in range(k):
                neigh_at_loss[i, a, 0] = pos[neighbours[i, a], 0]
                neigh_at_loss[i, a, 1] = pos[neighbours[i, a], 1]
            vel[i, 0] = vel[i, 1] = 0.0
    n_matched = 0
    for i in range(n):
        j = idx[i]
        if j < 0:
            seen[i] = False
            continue
        n_matched += 1
        if seen[i]:  # velocity only from consecutive sightings
            vx = (det[j, 0] - pos[i, 0]) / dt
            vy = (det[j, 1] - pos[i, 1]) / dt
            speed = np.sqrt(vx * vx + vy * vy)
            f = min(1.0, max_speed / max(speed, 1e-9))
            vx *= f
            vy *= f
            vel[i, 0] = smoothing * vx + (1 - smoothing) * vel[i, 0]
            vel[i, 1] = smoothing * vy + (1 - smoothing) * vel[i, 1]
        else:
            found[i] = True
            vel[i, 0] = vel[i, 1] = 0.0
        pos[i, 0], pos[i, 1] = det[j, 0], det[j, 1]
        seen[i] = True
        xy[i, 0], xy[i, 1] = np.float32(det[j, 0]), np.float32(det[j, 1])
    return xy, found, lost, n_matched
