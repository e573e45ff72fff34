"""The marker detector and tracker update as they were before they were rewritten for speed,
kept unchanged to pin the rewrite: on the same frames it must give the same bits.

Only the tests use this module.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from visemecap.rig.tracking.detect import Detections, DetectParams, _empty, auto_threshold
from visemecap.rig.tracking.track import _FORBIDDEN, MarkerTracker, TrackUpdate


def reference_detect_markers(
    image: np.ndarray,
    params: DetectParams | None = None,
    roi: tuple[int, int, int, int] | None = None,
    _edges: tuple[bool, bool, bool, bool] = (True, True, True, True),
) -> Detections:
    """Find bright round dots in a ``(height, width)`` ``uint8`` image.

    Parameters
    ----------
    roi : (x, y, w, h), optional
        Search only this rectangle (a tracker knows where the face is); positions are
        still in full-image pixels.

    Returns
    -------
    Detections
        Accepted blobs, in no particular order. A blob touching the image's border is
        rejected: part of it is outside, so its centroid would be pulled inwards (a marker
        leaving the frame is lost, not misplaced).
    """
    params = params or DetectParams()
    if roi is not None:
        h_img, w_img = image.shape
        x0, y0 = max(int(roi[0]), 0), max(int(roi[1]), 0)
        x1, y1 = min(int(roi[0] + roi[2]), w_img), min(int(roi[1] + roi[3]), h_img)
        sub = DetectParams(
            **{
                **params.__dict__,
                "exclude": [(x - x0, y - y0, w, h) for x, y, w, h in params.exclude],
            }
        )
        if params.threshold is None:  # the background estimate wants the whole frame
            sub.threshold = auto_threshold(image, params)
        edges = (x0 == 0, y0 == 0, x1 == w_img, y1 == h_img)  # the ROI's real image borders
        det = reference_detect_markers(image[y0:y1, x0:x1], sub, _edges=edges)
        det.xy += (x0, y0)
        return det
    t = float(params.threshold) if params.threshold is not None else auto_threshold(image, params)
    t_int = int(np.floor(t))
    _, binary = cv2.threshold(image, t_int, 255, cv2.THRESH_BINARY)
    for x, y, w, h in params.exclude:
        binary[max(y, 0) : y + h, max(x, 0) : x + w] = 0
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return _empty(t)
    rects = np.array([cv2.boundingRect(c) for c in contours], dtype=np.int64).reshape(-1, 4)
    all_rects = rects
    ids = np.arange(len(contours))
    max_side = int(np.ceil(2.5 * np.sqrt(params.max_area)))
    h_img, w_img = image.shape
    left, top, right, bottom = _edges
    inside = ~(
        (left & (rects[:, 0] == 0))
        | (top & (rects[:, 1] == 0))
        | (right & (rects[:, 0] + rects[:, 2] == w_img))
        | (bottom & (rects[:, 1] + rects[:, 3] == h_img))
    )
    small_enough = (rects[:, 2] <= max_side) & (rects[:, 3] <= max_side) & inside
    rejected = int((~small_enough).sum())
    rects, ids = rects[small_enough], ids[small_enough]
    if len(rects) == 0:
        return _empty(t, rejected)
    # Every blob in one stacked (n, k, k) window; its moments are one matrix product.
    k = int(rects[:, 2:].max()) + 2
    k += 1 - k % 2
    half = k // 2
    cx = np.minimum(np.maximum(rects[:, 0] + (rects[:, 2] - 1) // 2, half), w_img - 1 - half)
    cy = np.minimum(np.maximum(rects[:, 1] + (rects[:, 3] - 1) // 2, half), h_img - 1 - half)
    off = np.arange(-half, half + 1)
    rr, cc = (cy[:, None] + off)[:, :, None], (cx[:, None] + off)[:, None, :]
    win = image[rr, cc]
    own = _own_pixels(contours, all_rects, ids, rr, cc, image.shape)
    # max(I - T, 0) over the blob's own pixels: unbiased for symmetric dots, and a
    # neighbouring blob inside the window (clutter, the next marker) does not pull it
    w = np.maximum(win.reshape(len(win), -1).astype(np.float32) - t_int, 0.0) * own
    n_px = np.count_nonzero(w, axis=1)
    m = w @ _moment_basis(k)  # (n, 6): m00, m10, m01, m20, m02, m11 about the window centre
    m00 = m[:, 0]
    safe = np.where(m00 > 0, m00, 1.0)
    mx, my = m[:, 1] / safe, m[:, 2] / safe
    mu20 = m[:, 3] / safe - mx**2
    mu02 = m[:, 4] / safe - my**2
    mu11 = m[:, 5] / safe - mx * my
    root = np.sqrt(np.maximum((mu20 - mu02) ** 2 + 4 * mu11**2, 0.0))
    big = (mu20 + mu02 + root) / 2
    small = (mu20 + mu02 - root) / 2
    inertia = np.where(big > 0, small / np.where(big > 0, big, 1.0), 1.0)
    ok = (
        (m00 > 0)
        & (n_px >= params.min_area)
        & (n_px <= params.max_area)
        & (inertia >= params.min_inertia)
    )
    rejected += int((~ok).sum())
    xy = np.stack([cx + mx, cy + my], axis=1)[ok]
    return Detections(
        xy=xy.astype(np.float64),
        area=n_px[ok].astype(np.int32),
        flux=m00[ok].astype(np.float32),
        inertia=inertia[ok].astype(np.float32),
        threshold=t,
        n_rejected=rejected,
    )


def _own_pixels(contours, all_rects, ids, rr, cc, shape) -> np.ndarray:
    """``(n, k*k)`` bool: which pixels of each blob's window ``(rr, cc)`` are the blob's own.

    The blob's bounding rectangle, which already leaves out every other blob of the window;
    only where another blob's rectangle overlaps this one's (touching diagonals) are the
    blobs drawn, to tell their pixels apart.
    """
    rects = all_rects[ids]
    x0, y0 = all_rects[:, 0], all_rects[:, 1]
    x1, y1 = x0 + all_rects[:, 2], y0 + all_rects[:, 3]  # exclusive
    rows, cols = rr[:, :, 0], cc[:, 0, :]  # (n, k) image rows and columns of each window
    own = ((rows >= rects[:, 1, None]) & (rows < (rects[:, 1] + rects[:, 3])[:, None]))[
        :, :, None
    ] & ((cols >= rects[:, 0, None]) & (cols < (rects[:, 0] + rects[:, 2])[:, None]))[:, None]
    overlap = (
        (x0[None] < (rects[:, 0] + rects[:, 2])[:, None])
        & (x1[None] > rects[:, 0, None])
        & (y0[None] < (rects[:, 1] + rects[:, 3])[:, None])
        & (y1[None] > rects[:, 1, None])
    )
    overlap[np.arange(len(ids)), ids] = False
    tangled = np.nonzero(overlap.any(axis=1))[0]
    if len(tangled):
        labels = np.zeros(shape, np.int32)  # contour i + 1 on its pixels (filled)
        for j in ids[tangled]:  # blobs never share pixels: drawing these is enough
            cv2.drawContours(labels, contours, int(j), int(j) + 1, thickness=cv2.FILLED)
        own[tangled] &= labels[rr[tangled], cc[tangled]] == (ids[tangled] + 1)[:, None, None]
    return own.reshape(len(ids), -1)


_BASES: dict[int, np.ndarray] = {}


def _moment_basis(k: int) -> np.ndarray:
    """(k*k, 6) float32: 1, x, y, x^2, y^2, xy of a k x k window's pixels about its centre."""
    if k not in _BASES:
        off = np.arange(k, dtype=np.float32) - k // 2
        y, x = np.meshgrid(off, off, indexing="ij")
        x, y = x.ravel(), y.ravel()
        _BASES[k] = np.stack([np.ones_like(x), x, y, x * x, y * y, x * y], axis=1)
    return _BASES[k]


class ReferenceTracker(MarkerTracker):
    """:class:`MarkerTracker` with its prediction and update as they were."""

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

    def update(self, detections_xy, host_ns: int) -> TrackUpdate:
        """Assign one frame's detections ``(n_det, 2)`` px to the markers."""
        p = self.params
        det = np.asarray(detections_xy, dtype=np.float64).reshape(-1, 2)
        pred = self.predict(host_ns)
        idx = np.full(self.n, -1, dtype=np.int64)
        if len(det):
            dist = np.linalg.norm(pred[:, None, :] - det[None, :, :], axis=2)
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
        speed = np.linalg.norm(v_new, axis=1, keepdims=True)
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
