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
        self.neighbours = np.argsort(d, axis=1)[:, :k] if k > 0 else np.zeros((self.n, 0), int)
        # where each lost marker's neighbours were when it was lost
        self.neigh_at_loss = np.full((self.n, max(k, 0), 2), np.nan)
        self.pos_at_loss = self.pos.copy()
        self.neigh_at_loss[~self.seen] = self.pos[self.neighbours[~self.seen]]

    def predict(self, host_ns: int) -> np.ndarray:
        """Predicted ``(n_markers, 2)`` positions at ``host_ns``."""
        dt = min((host_ns - self.last_ns) * 1e-9, self.params.max_extrapolate_s)
        pred = self.pos + self.vel * dt
        lost = ~self.seen
        if lost.any() and self.neighbours.shape[1]:
            nb = self.neighbours[lost]
            moved = self.pos[nb] - self.neigh_at_loss[lost]
            valid = self.seen[nb] & np.isfinite(moved).all(axis=2)
            moved[~valid] = 0.0
            # mean motion of the visible neighbours since the marker was lost (none: no shift)
            shift = moved.sum(axis=1) / np.maximum(valid.sum(axis=1), 1)[:, None]
            pred[lost] = self.pos_at_loss[lost] + shift
        return pred

    @property
    def n_seen(self) -> int:
        return int(self.seen.sum())

    def update(self, detections_xy, host_ns: int) -> TrackUpdate:
        """Assign one frame's detections ``(n_det, 2)`` px to the markers."""
        p = self.params
        det = np.asarray(detections_xy, dtype=np.float64).reshape(-1, 2)
        pred = self.predict(host_ns)
        idx = np.full(self.n, -1, dtype=np.int64)
        if len(det):
            # x and y apart: NumPy's loops are slow over a last axis of length 2 (same
            # arithmetic as np.linalg.norm, so the same bits)
            dx = pred[:, 0, None] - det[:, 0]
            dy = pred[:, 1, None] - det[:, 1]
            dist = np.sqrt(dx * dx + dy * dy)
            gate = np.where(self.seen, p.gate_px, p.reacquire_gate_px)[:, None]
            cost = dist + np.where(self.seen, 0.0, p.reacquire_penalty_px)[:, None]
            cost = np.where(dist <= gate, cost, _FORBIDDEN)
            rows, cols = linear_sum_assignment(cost)
            good = cost[rows, cols] < _FORBIDDEN
            idx[rows[good]] = cols[good]
            lost_m = np.nonzero(idx < 0)[0]
            taken = np.zeros(len(det), bool)
            taken[idx[idx >= 0]] = True
            free = np.nonzero(~taken)[0]
            if len(lost_m) and len(free):
                d2 = dist[np.ix_(lost_m, free)]
                r2, c2 = linear_sum_assignment(np.where(d2 <= p.rescue_gate_px, d2, _FORBIDDEN))
                ok = d2[r2, c2] <= p.rescue_gate_px
                idx[lost_m[r2[ok]]] = free[c2[ok]]
        now = idx >= 0
        dt = max((host_ns - self.last_ns) * 1e-9, 1e-6)
        new_pos = det[idx[now]]
        # velocity only from consecutive sightings
        both = now & self.seen
        v_new = (det[idx[both]] - self.pos[both]) / dt
        vx, vy = v_new[:, 0], v_new[:, 1]
        speed = np.sqrt(vx * vx + vy * vy)[:, None]
        v_new *= np.minimum(1.0, p.max_speed_px_s / np.maximum(speed, 1e-9))
        a = p.velocity_smoothing
        self.vel[both] = a * v_new + (1 - a) * self.vel[both]
        self.vel[now & ~self.seen] = 0.0
        lost = self.seen & ~now
        found = now & ~self.seen
        # positions at the moment of loss, for neighbour-carried prediction
        self.pos_at_loss[lost] = self.pos[lost]
        self.neigh_at_loss[lost] = self.pos[self.neighbours[lost]]
        self.vel[lost] = 0.0
        self.pos[now] = new_pos
        self.seen = now
        self.last_ns = int(host_ns)
        xy = np.full((self.n, 2), np.nan, dtype=np.float32)
        xy[now] = new_pos
        return TrackUpdate(xy, idx, found, lost, int(len(det) - now.sum()))
