"""The marker detector and tracker update as vectorised NumPy, as they were before their
inner loops were compiled: kept to measure the compiled ones against
(``benchmarks/rig_throughput.py``) and to pin their rows, with
:mod:`tests.rig.reference_tracking` (the implementation before this one; both give the same
bits).

Only the tests and the benchmarks use this module.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from tests.rig.reference_tracking import ReferenceTracker, _moment_basis
from visemecap.rig.tracking.detect import Detections, DetectParams, _empty, auto_threshold
from visemecap.rig.tracking.track import _FORBIDDEN, TrackUpdate


def vectorised_detect_markers(
    image: np.ndarray,
    params: DetectParams | None = None,
    roi: tuple[int, int, int, int] | None = None,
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
    if roi is None:
        t = params.threshold if params.threshold is not None else auto_threshold(image, params)
        return _detect(image, float(t), params, params.exclude, (True, True, True, True))
    h_img, w_img = image.shape
    x0, y0 = max(int(roi[0]), 0), max(int(roi[1]), 0)
    x1, y1 = min(int(roi[0] + roi[2]), w_img), min(int(roi[1] + roi[3]), h_img)
    # the background estimate wants the whole frame
    t = params.threshold if params.threshold is not None else auto_threshold(image, params)
    exclude = [(x - x0, y - y0, w, h) for x, y, w, h in params.exclude]
    edges = (x0 == 0, y0 == 0, x1 == w_img, y1 == h_img)  # the ROI's real image borders
    det = _detect(image[y0:y1, x0:x1], float(t), params, exclude, edges)
    det.xy += (x0, y0)
    return det


def _detect(image, t: float, params: DetectParams, exclude, edges) -> Detections:
    """:func:`detect_markers` on ``image`` (the whole frame or a region of it) with the
    threshold ``t``; ``edges`` says which of its sides (left, top, right, bottom) are the
    frame's borders. Written in few, whole-array steps: per step NumPy's call overhead
    costs more than the arithmetic on ~30 small windows."""
    t_int = int(np.floor(t))
    _, binary = cv2.threshold(image, t_int, 255, cv2.THRESH_BINARY)
    for x, y, w, h in exclude:
        binary[max(y, 0) : y + h, max(x, 0) : x + w] = 0
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return _empty(t)
    all_rects = np.array([cv2.boundingRect(c) for c in contours], dtype=np.int64)
    h_img, w_img = image.shape
    max_side = math.ceil(2.5 * math.sqrt(params.max_area))
    keep = (all_rects[:, 2:] <= max_side).all(axis=1)
    # a blob touching a side that is the frame's border is partly outside: rejected
    for touching, side in zip(edges, _SIDES):
        if touching:
            keep &= side(all_rects, w_img, h_img)
    ids = np.flatnonzero(keep)
    rejected = len(all_rects) - len(ids)
    if len(ids) == 0:
        return _empty(t, rejected)
    rects = all_rects[ids]
    n = len(ids)
    # Every blob in one stacked (n, k, k) window; its moments are one matrix product.
    k = int(rects[:, 2:].max()) + 2
    k += 1 - k % 2
    half = k // 2
    # (NumPy's loops cost per innermost run: coordinates as separate 1-D arrays, not (n, 2))
    x, y, w, h = rects.T
    cx = np.minimum(np.maximum(x + (w - 1) // 2, half), w_img - 1 - half)
    cy = np.minimum(np.maximum(y + (h - 1) // 2, half), h_img - 1 - half)
    off = np.arange(-half, half + 1)
    rr, cc = (cy[:, None] + off)[:, :, None], (cx[:, None] + off)[:, None, :]
    win = image[rr, cc]  # (n, k, k)
    # max(I - T, 0) (saturating uint8 subtraction) over the blob's own pixels: unbiased for
    # symmetric dots, and a neighbouring blob inside the window (clutter, the next marker)
    # does not pull it. Own pixels: the blob's bounding rectangle, which already leaves out
    # every other blob of the window but where another blob's rectangle overlaps this one's
    # (touching diagonals); there the blobs are drawn to tell their pixels apart.
    rows, cols = rr[:, :, 0], cc[:, 0, :]  # (n, k) image rows and columns of each window
    in_rows = (rows >= y[:, None]) & (rows < (y + h)[:, None])
    in_cols = (cols >= x[:, None]) & (cols < (x + w)[:, None])
    win = cv2.subtract(win.reshape(n, k * k), t_int).reshape(n, k, k)  # one channel
    win *= in_rows[:, :, None] & in_cols[:, None, :]
    tangled = _tangled(all_rects, ids)
    if len(tangled):
        labels = np.zeros((h_img, w_img), np.int32)  # contour i + 1 on its pixels (filled)
        for j in ids[tangled]:  # blobs never share pixels: drawing these is enough
            cv2.drawContours(labels, contours, int(j), int(j) + 1, thickness=cv2.FILLED)
        lab = labels[rr[tangled], cc[tangled]]
        win[tangled] *= lab == (ids[tangled] + 1)[:, None, None]
    win = win.reshape(n, k * k)
    n_px = np.count_nonzero(win, axis=1)
    m = win.astype(np.float32) @ _moment_basis(k)  # (n, 6): m00, m10, m01, m20, m02, m11
    m00 = m[:, 0]
    safe = np.where(m00 > 0, m00, 1.0)
    q = m / safe[:, None]  # moments about the window centre per unit weight
    mx, my = q[:, 1], q[:, 2]
    mu20 = q[:, 3] - mx**2
    mu02 = q[:, 4] - my**2
    mu11 = q[:, 5] - mx * my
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
    ok_ids = np.flatnonzero(ok)
    rejected += n - len(ok_ids)
    xy = np.empty((len(ok_ids), 2))
    xy[:, 0] = cx[ok_ids] + mx[ok_ids]
    xy[:, 1] = cy[ok_ids] + my[ok_ids]
    return Detections(
        xy=xy,
        area=n_px[ok_ids].astype(np.int32),
        flux=m00[ok_ids].astype(np.float32),
        inertia=inertia[ok_ids].astype(np.float32),
        threshold=t,
        n_rejected=rejected,
    )


#: per side of an image (left, top, right, bottom): which ``(x, y, w, h)`` rectangles do
#: not touch it
_SIDES = (
    lambda r, w_img, h_img: r[:, 0] != 0,
    lambda r, w_img, h_img: r[:, 1] != 0,
    lambda r, w_img, h_img: r[:, 0] + r[:, 2] != w_img,
    lambda r, w_img, h_img: r[:, 1] + r[:, 3] != h_img,
)


def _tangled(all_rects: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Positions in ``ids`` of the blobs whose bounding rectangle overlaps another blob's
    (any blob of the frame, kept or rejected)."""
    x0, y0, w, h = all_rects.T
    x1, y1 = x0 + w, y0 + h  # exclusive
    a0, b0, a1, b1 = x0[ids, None], y0[ids, None], x1[ids, None], y1[ids, None]
    overlap = (x0 < a1) & (x1 > a0) & (y0 < b1) & (y1 > b0)  # (n, n_all)
    # every blob overlaps itself: tangled are those overlapping at least one more
    return np.flatnonzero(overlap.sum(axis=1) > 1)


class VectorisedTracker(ReferenceTracker):
    """:class:`MarkerTracker` with its prediction (unchanged from
    :class:`~tests.rig.reference_tracking.ReferenceTracker`) and update in vectorised NumPy."""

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
