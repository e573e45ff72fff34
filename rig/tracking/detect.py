"""Bright-dot marker detection with intensity-weighted sub-pixel centroids.

Threshold, external contours, then per blob the centroid of ``max(I - T, 0)`` over the
blob's own pixels: for a symmetric spot this weighting is unbiased and about 3x more accurate than a
binary centroid. Blobs that are too small, too big or not round (merged or
smeared dots, specular glints along an edge) are rejected. Pixel centres lie on integers
(OpenCV's convention).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numba import njit


@dataclass
class DetectParams:
    """Detection settings.

    Attributes
    ----------
    threshold : int or None
        Fixed grey-level threshold; ``None`` picks ``background + max(k_sigma*noise,
        min_contrast)`` per frame from a sparse sample of the image.
    k_sigma, min_contrast : float
        Automatic threshold: multiples of the robust noise sigma, and a floor in grey levels.
    min_area, max_area : int
        Accepted blob size in pixels above threshold.
    min_inertia : float
        Minimum ratio of the small to the large eigenvalue of the blob's weighted second
        moments (1 = round, 0 = a line).
    exclude : list of (x, y, w, h)
        Image rectangles never searched (e.g. the metronome LED).
    """

    threshold: int | None = None
    k_sigma: float = 8.0
    min_contrast: float = 25.0
    min_area: int = 3
    max_area: int = 400
    min_inertia: float = 0.35
    exclude: list[tuple[int, int, int, int]] = field(default_factory=list)


@dataclass
class Detections:
    """Blobs found in one frame.

    Attributes
    ----------
    xy : (n, 2) float64
        Intensity-weighted centroids in px (x right, y down, pixel centres on integers).
    area : (n,) int32
        Pixels above threshold.
    flux : (n,) float32
        Sum of ``I - T`` over the blob (grey levels * px).
    inertia : (n,) float32
        Roundness, see :class:`DetectParams`.
    threshold : float
        Threshold used.
    n_rejected : int
        Blobs rejected for size or shape.
    """

    xy: np.ndarray
    area: np.ndarray
    flux: np.ndarray
    inertia: np.ndarray
    threshold: float
    n_rejected: int


def auto_threshold(image: np.ndarray, params: DetectParams) -> float:
    """Background level plus a noise margin from every 8th pixel (cheap, robust to dots)."""
    sample = image[::8, ::8].ravel()
    bg = float(np.median(sample))
    mad = float(np.median(np.abs(sample.astype(np.int16) - int(round(bg)))))
    sigma = max(1.4826 * mad, 0.5)
    return bg + max(params.k_sigma * sigma, params.min_contrast)


def detect_markers(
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
    image = np.ascontiguousarray(image)  # the compiled loops take one memory layout
    # the background estimate wants the whole frame
    t = params.threshold if params.threshold is not None else auto_threshold(image, params)
    h_img, w_img = image.shape
    if roi is None:
        box, exclude, edges = (0, 0, w_img, h_img), params.exclude, (True, True, True, True)
    else:
        x0, y0 = max(int(roi[0]), 0), max(int(roi[1]), 0)
        x1, y1 = min(int(roi[0] + roi[2]), w_img), min(int(roi[1] + roi[3]), h_img)
        box = (x0, y0, x1, y1)
        exclude = [(x - x0, y - y0, w, h) for x, y, w, h in params.exclude]
        edges = (x0 == 0, y0 == 0, x1 == w_img, y1 == h_img)  # the ROI's real image borders
    return _detect(image, box, float(t), params, exclude, edges)


def _detect(frame, box, t: float, params: DetectParams, exclude, edges) -> Detections:
    """:func:`detect_markers` on the rectangle ``box = (x0, y0, x1, y1)`` of ``frame`` (the
    whole frame or a region of it) with the threshold ``t``; ``edges`` says which of its sides
    (left, top, right, bottom) are the frame's borders. OpenCV finds the blobs (threshold and
    external contours); two compiled loops bound, choose and measure them."""
    x0, y0, x1, y1 = box
    image = frame[y0:y1, x0:x1]
    t_int = math.floor(t)
    _, binary = cv2.threshold(image, t_int, 255, cv2.THRESH_BINARY)
    for x, y, w, h in exclude:
        binary[max(y, 0) : y + h, max(x, 0) : x + w] = 0
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return _empty(t)
    # every contour's points in one array: one call measures all their rectangles
    points = np.concatenate(contours).reshape(-1, 2)
    lengths = np.fromiter(map(len, contours), np.int64, len(contours))
    h_img, w_img = image.shape
    max_side = math.ceil(2.5 * math.sqrt(params.max_area))
    rects, ids, tangled, n_tangled = _choose_blobs(
        points, lengths, max_side, np.array(edges), w_img, h_img
    )
    if len(ids) == 0:
        return _empty(t, len(rects))
    labels = _NO_LABELS
    if n_tangled:
        # blobs whose rectangles overlap another's: drawn, so each counts only its own pixels
        labels = np.zeros((h_img, w_img), np.int32)  # contour i + 1 on its pixels (filled)
        for j in ids[tangled]:  # blobs never share pixels: drawing these is enough
            cv2.drawContours(labels, contours, int(j), int(j) + 1, thickness=cv2.FILLED)
    xy, area, flux, inertia = _measure_blobs(
        frame,
        x0,
        y0,
        x1,
        y1,
        t_int,
        rects,
        ids,
        tangled,
        labels,
        float(params.min_area),  # one type whatever the config gave: one compilation
        float(params.max_area),
        np.float32(params.min_inertia),  # compared in float32, as the roundness is
    )
    return Detections(xy, area, flux, inertia, t, len(rects) - len(xy))


_NO_LABELS = np.zeros((0, 0), np.int32)


@njit(cache=True)
def _choose_blobs(points, lengths, max_side, edges, w_img, h_img):
    """Every blob's bounding rectangle; the blobs that may be markers, and which of them are
    tangled with another blob.

    Parameters
    ----------
    points : (n_points, 2) int32
        The blobs' contours one after the other (x, y px).
    lengths : (n_all,) int64
        Points per contour.
    max_side : int
        Longest accepted side.
    edges : (4,) bool
        Whether the left, top, right, bottom sides of the image are the frame's borders: a
        blob touching one is partly outside the frame and rejected.
    w_img, h_img : int
        Image size in px.

    Returns
    -------
    rects : (n_all, 4) int64
        Every blob's bounding rectangle ``(x, y, w, h)`` in px (as ``cv2.boundingRect``).
    ids : (n,) int64
        Positions in ``rects`` of the blobs kept, ascending.
    tangled : (n,) bool
        Whether the blob's rectangle overlaps that of another blob (any blob, kept or not).
    n_tangled : int
    """
    n_all = lengths.shape[0]
    rects = np.empty((n_all, 4), np.int64)
    start = 0
    for i in range(n_all):
        x0 = x1 = points[start, 0]
        y0 = y1 = points[start, 1]
        for p in range(start + 1, start + lengths[i]):
            x0, x1 = min(x0, points[p, 0]), max(x1, points[p, 0])
            y0, y1 = min(y0, points[p, 1]), max(y1, points[p, 1])
        rects[i, 0], rects[i, 1], rects[i, 2], rects[i, 3] = x0, y0, x1 - x0 + 1, y1 - y0 + 1
        start += lengths[i]
    ids = np.empty(n_all, np.int64)
    n = 0
    for i in range(n_all):
        x, y, w, h = rects[i, 0], rects[i, 1], rects[i, 2], rects[i, 3]
        if w > max_side or h > max_side:
            continue
        if (edges[0] and x == 0) or (edges[1] and y == 0):
            continue
        if (edges[2] and x + w == w_img) or (edges[3] and y + h == h_img):
            continue
        ids[n] = i
        n += 1
    ids = ids[:n]
    tangled = np.zeros(n, np.bool_)
    n_tangled = 0
    for a in range(n):
        i = ids[a]
        ax0, ay0 = rects[i, 0], rects[i, 1]
        ax1, ay1 = ax0 + rects[i, 2], ay0 + rects[i, 3]  # exclusive
        for j in range(n_all):
            if j == i:
                continue
            bx0, by0 = rects[j, 0], rects[j, 1]
            if bx0 < ax1 and bx0 + rects[j, 2] > ax0 and by0 < ay1 and by0 + rects[j, 3] > ay0:
                tangled[a] = True
                n_tangled += 1
                break
    return rects, ids, tangled, n_tangled


@njit(cache=True)
def _measure_blobs(
    frame, x0, y0, x1, y1, t_int, rects, ids, tangled, labels, min_area, max_area, min_inertia
):
    """Intensity-weighted centroid, size and roundness of each chosen blob; the accepted ones.

    Each blob is measured in a ``k x k`` window (``k`` odd, the largest chosen rectangle's
    side + 2, the same for all) centred on its rectangle's centre pixel and moved inwards at
    the image's sides; the weight ``max(I - T, 0)`` counts over the blob's own pixels: its
    rectangle, and where the rectangle is tangled with another blob's, its drawn pixels.

    Parameters
    ----------
    frame : (height, width) uint8
        The whole frame; the image searched is ``frame[y0:y1, x0:x1]``, and ``rects``,
        ``labels`` and the window positions are in its pixels.
    t_int : int
        Threshold, grey levels.
    rects, ids, tangled
        From :func:`_choose_blobs`.
    labels : (y1 - y0, x1 - x0) int32
        Contour ``i + 1`` drawn on each tangled blob's pixels (unused when none is tangled).
    min_area, max_area : float
        Accepted pixel count.
    min_inertia : float32
        Accepted roundness.

    Returns
    -------
    xy : (m, 2) float64
        Centroids in frame px. The moments are summed as integers (exact) and taken to
        float32, where the moments about the window centre, the second central moments and
        the roundness are computed as the vectorised float32 steps did, so the bits agree
        wherever that float32 matrix product was exact: every sum below 2**24, which holds
        for any blob of up to 13 x 13 px (255 * 169 px * 13**2 < 2**24) unless its window
        is moved inwards at a side of the image in a frame with a far larger blob. Beyond
        that the product's rounding depended on the BLAS's order of summation; this is the
        exact moment rounded once.
    area : (m,) int32
    flux : (m,) float32
    inertia : (m,) float32
    """
    h_img, w_img = y1 - y0, x1 - x0
    n = ids.shape[0]
    k = 0
    for a in range(n):
        k = max(k, rects[ids[a], 2], rects[ids[a], 3])
    k += 2
    k += 1 - k % 2
    half = k // 2
    xy = np.empty((n, 2))
    area = np.empty(n, np.int32)
    flux = np.empty(n, np.float32)
    inertia = np.empty(n, np.float32)
    one, two, four = np.float32(1.0), np.float32(2.0), np.float32(4.0)
    m = 0
    for a in range(n):
        i = ids[a]
        x, y, w, h = rects[i, 0], rects[i, 1], rects[i, 2], rects[i, 3]
        cx = min(max(x + (w - 1) // 2, half), w_img - 1 - half)
        cy = min(max(y + (h - 1) // 2, half), h_img - 1 - half)
        s00 = s10 = s01 = s20 = s02 = s11 = 0
        n_px = 0
        # the rectangle's pixels inside the window: every other pixel weighs 0
        for r in range(max(y, cy - half), min(y + h, cy + half + 1)):
            dy = r - cy
            for c in range(max(x, cx - half), min(x + w, cx + half + 1)):
                v = np.int64(frame[y0 + r, x0 + c]) - t_int
                if v <= 0:
                    continue
                if tangled[a] and labels[r, c] != i + 1:
                    continue
                v = min(v, 255)  # saturating uint8 subtraction
                dx = c - cx
                n_px += 1
                s00 += v
                s10 += v * dx
                s01 += v * dy
                s20 += v * dx * dx
                s02 += v * dy * dy
                s11 += v * dx * dy
        m00 = np.float32(s00)
        safe = m00 if m00 > 0 else one
        mx, my = np.float32(s10) / safe, np.float32(s01) / safe
        mu20 = np.float32(s20) / safe - mx * mx
        mu02 = np.float32(s02) / safe - my * my
        mu11 = np.float32(s11) / safe - mx * my
        d = mu20 - mu02
        root = np.sqrt(max(d * d + four * (mu11 * mu11), np.float32(0.0)))
        big = (mu20 + mu02 + root) / two
        small = (mu20 + mu02 - root) / two
        roundness = small / big if big > 0 else one
        if not (m00 > 0 and min_area <= n_px <= max_area and roundness >= min_inertia):
            continue
        xy[m, 0] = (np.float64(cx) + np.float64(mx)) + x0
        xy[m, 1] = (np.float64(cy) + np.float64(my)) + y0
        area[m] = n_px
        flux[m] = m00
        inertia[m] = roundness
        m += 1
    return xy[:m], area[:m], flux[:m], inertia[:m]


def _empty(t: float, rejected: int = 0) -> Detections:
    return Detections(
        np.zeros((0, 2)),
        np.zeros(0, np.int32),
        np.zeros(0, np.float32),
        np.zeros(0, np.float32),
        t,
        rejected,
    )
