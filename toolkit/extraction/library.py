"""The viseme library: Types 0–4 of the paper's Section 4, per speaker and speed, for 7 PCs.

Cells and their keys (``docs/library-schema.md`` has the JSON layout):

* positions in a VCV take ``t V1 C V2 t``: ``t1`` (carrier before V1), ``V1``, ``C``, ``V2``,
  ``t2`` (carrier after V2);
* **Type 0** (``static``): key = viseme (``"a"``, ``"B"``, ``"NEUTRAL"``): mean, min and max of
  the held take's plateau (the middle 0.4 s of the hold);
* **Type 1**: key = viseme; vowels pooled over both positions and every consonant, consonants
  over all their VCV contexts; the carrier /t/ has its own cell ``"carrier"`` (it is outside
  the VCV, so it is not mixed into the consonant D of ``taDat``);
* **Type 2**: consonants as Type 1 (key = viseme); vowels by position, ``"a:V1"`` (the vowel
  that starts the VCV) and ``"a:V2"`` (the one that ends it); carriers ``"carrier:t1"``,
  ``"carrier:t2"``;
* **Type 3**: key = ``"<item>:<position>"``, e.g. ``"aNo:V1"`` (the /a/ of aNo: depends on its
  position, the consonant and the vowel on the other side), ``"aNo:C"``, ``"aNo:V2"``, also
  ``"aNo:t1"`` and ``"aNo:t2"`` for the carriers;
* **Type 4**: key = ``"<item>:<from>-<to>"`` for the four segments ``t1-V1``, ``V1-C``,
  ``C-V2``, ``V2-t2`` of each item: per execution, the minimum and maximum of the smoothed
  acceleration S'' (Savitzky–Golay, :data:`~visemecap.kinematics.ACCEL_S`) over the
  frames between the two labelled instants; the cell's range is the envelope (min of minima,
  max of maxima) over the executions, and its bound ``lambda = max(|lower|, |upper|)``.

A centre is the mean over executions, a range (lower, upper) the min and max over them, of the
lightly smoothed curve at the labelled instant. Every cell records how many executions back it
(``count``) and is flagged ``low_count`` below the library's ``min_count``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from visemecap import __version__, kinematics
from visemecap.corpus import Corpus, load_corpus
from visemecap.errors import InputError
from visemecap.face_model import N_PCS
from visemecap.frame_rate import NOMINAL_FPS

SCHEMA = "visemecap.viseme-library"
SCHEMA_VERSION = 1
POSITIONS = ("t1", "V1", "C", "V2", "t2")
SEGMENTS = ("t1-V1", "V1-C", "C-V2", "V2-t2")
TYPES = ("type0", "type1", "type2", "type3", "type4")
STATIC_PLATEAU_S = 0.4  # the middle of a held viseme used for Type 0
DEFAULT_MIN_COUNT = 5


@dataclass(frozen=True)
class Cell:
    """One viseme cell: ``centre``, ``lower``, ``upper`` (7,) PC values; ``count`` executions."""

    centre: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    count: int


@dataclass(frozen=True)
class AccelCell:
    """A Type 4 cell: ``lower``, ``upper`` (7,) acceleration in PC units/s² over a segment."""

    lower: np.ndarray
    upper: np.ndarray
    count: int

    @property
    def bound(self) -> np.ndarray:
        """lambda of the paper's Eq. 2.5 (7,): the largest magnitude seen."""
        return np.maximum(np.abs(self.lower), np.abs(self.upper))


@dataclass
class VisemeLibrary:
    """Viseme cells of one speaker at one speed (see the module docstring for the keys).

    ``cells[type]`` maps key -> :class:`Cell` for ``type0`` .. ``type3`` and key ->
    :class:`AccelCell` for ``type4``. ``min_count`` sets the ``low_count`` flag.
    """

    speaker: str
    speed_spm: float
    cells: dict[str, dict]
    min_count: int = DEFAULT_MIN_COUNT
    fps: float = NOMINAL_FPS
    label_sources: dict = field(default_factory=dict)  # e.g. {"auto": 1430, "manual": 10}
    takes_used: int = 0
    takes_skipped: dict = field(default_factory=dict)  # reason -> count
    software_version: str = __version__

    def cell(self, viseme_type: str, key: str):
        """The cell ``key`` of ``viseme_type`` (InputError naming what the library lacks)."""
        table = self.cells.get(viseme_type)
        if table is None:
            raise InputError(
                f"the viseme library has no {viseme_type} data "
                f"(types present: {', '.join(k for k, v in self.cells.items() if v) or 'none'})"
            )
        try:
            return table[key]
        except KeyError:
            raise InputError(
                f"the viseme library ({self.speaker}, {self.speed_spm:g} spm) has no {viseme_type} "
                f"cell '{key}': the corpus this library was extracted from did not contain it "
                f"(or none of its takes were labelled)"
            ) from None

    def low_count(self, cell) -> bool:
        return cell.count < self.min_count

    # -- JSON ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The JSON document of ``docs/library-schema.md``."""

        def num(a):
            return [None if not np.isfinite(v) else float(v) for v in np.asarray(a, float)]

        types = {}
        for t in TYPES:
            out = {}
            for key, c in sorted(self.cells.get(t, {}).items()):
                if isinstance(c, AccelCell):
                    out[key] = {
                        "lower": num(c.lower),
                        "upper": num(c.upper),
                        "bound": num(c.bound),
                        "count": int(c.count),
                        "low_count": self.low_count(c),
                    }
                else:
                    out[key] = {
                        "centre": num(c.centre),
                        "lower": num(c.lower),
                        "upper": num(c.upper),
                        "count": int(c.count),
                        "low_count": self.low_count(c),
                    }
            types[t] = out
        return {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "speaker": self.speaker,
            "speed_spm": float(self.speed_spm),
            "fps": float(self.fps),
            "n_pcs": N_PCS,
            "units": {"centre": "PC coordinate", "acceleration": "PC coordinate / s^2"},
            "min_count": int(self.min_count),
            "label_sources": dict(self.label_sources),
            "takes_used": int(self.takes_used),
            "takes_skipped": dict(self.takes_skipped),
            "software_version": self.software_version,
            "accel_window_s": kinematics.ACCEL_S,
            "value_window_s": kinematics.SMOOTH_S,
            "types": types,
        }

    @classmethod
    def from_dict(cls, d: dict) -> VisemeLibrary:
        """Inverse of :meth:`to_dict`; InputError on a document of another schema/version."""
        if not isinstance(d, dict) or d.get("schema") != SCHEMA:
            found = d.get("schema") if isinstance(d, dict) else type(d).__name__
            raise InputError(
                f"not a viseme library (schema is {found!r}, "
                f"expected {SCHEMA!r}); create one with 'toolkit extract'"
            )
        if d.get("schema_version") != SCHEMA_VERSION:
            raise InputError(
                f"viseme library schema version {d.get('schema_version')} is not "
                f"supported (this software reads version {SCHEMA_VERSION}); "
                f"re-run 'toolkit extract'"
            )

        def arr(v):
            return np.array([np.nan if x is None else x for x in v], float)

        try:
            cells: dict[str, dict] = {}
            for t in TYPES:
                table = {}
                for key, c in d["types"].get(t, {}).items():
                    if t == "type4":
                        table[key] = AccelCell(arr(c["lower"]), arr(c["upper"]), int(c["count"]))
                    else:
                        table[key] = Cell(
                            arr(c["centre"]), arr(c["lower"]), arr(c["upper"]), int(c["count"])
                        )
                cells[t] = table
            return cls(
                speaker=d["speaker"],
                speed_spm=float(d["speed_spm"]),
                cells=cells,
                min_count=int(d["min_count"]),
                fps=float(d.get("fps", NOMINAL_FPS)),
                label_sources=dict(d.get("label_sources", {})),
                takes_used=int(d.get("takes_used", 0)),
                takes_skipped=dict(d.get("takes_skipped", {})),
                software_version=str(d.get("software_version", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(
                f"viseme library is malformed ({type(exc).__name__}: {exc}); "
                f"re-run 'toolkit extract'"
            ) from None


# --------------------------------------------------------------------------------------------
# extraction
# --------------------------------------------------------------------------------------------
@dataclass
class LabelledTake:
    """One labelled take: what extraction and the evaluation need of it.

    Attributes
    ----------
    times_s : (n,) s, the curves' sample times.
    pcs : (n, p) the recorded PC curves: p = 7, or the evaluated PCs' columns only where the
        evaluation sends a take to a worker (:func:`toolkit.evaluation.inputs.select_pcs`).
    instants_s : (k,) s, the labelled instants of ``sequence`` (k visemes).
    label_source : "manual" | "auto" (| "truth" in checks against a simulator).
    repetition : the take's repetition number, None where it is not known (it is only needed
        by the evaluation's leave-one-repetition-out).
    """

    take_id: str
    kind: str  # vcv | static | word
    item: str
    sequence: tuple[str, ...]
    times_s: np.ndarray
    pcs: np.ndarray
    instants_s: np.ndarray
    label_source: str
    repetition: int | None = None

    @classmethod
    def of(cls, curves, labels, repetition: int | None = None) -> LabelledTake:
        """The labelled take of one take's curves (an analysis file's take: ``take_id``,
        ``kind``, ``item``, ``sequence``, ``times_s``, ``pcs``) and its labels (``times_s``,
        ``source``)."""
        return cls(
            curves.take_id,
            curves.kind,
            curves.item,
            tuple(curves.sequence),
            np.asarray(curves.times_s, float),
            np.asarray(curves.pcs, float),
            np.asarray(labels.times_s, float),
            labels.source,
            repetition,
        )


def _group(keys: list[str], values: np.ndarray) -> dict[str, Cell]:
    """Mean / min / max / count of ``values`` (m, 7) grouped by ``keys`` (m,)."""
    if not keys:
        return {}
    names, inv = np.unique(np.asarray(keys), return_inverse=True)
    g = len(names)
    count = np.bincount(inv, minlength=g)
    total = np.zeros((g, values.shape[1]))
    np.add.at(total, inv, values)
    lo = np.full((g, values.shape[1]), np.inf)
    hi = np.full((g, values.shape[1]), -np.inf)
    np.minimum.at(lo, inv, values)
    np.maximum.at(hi, inv, values)
    centre = total / count[:, None]
    return {str(k): Cell(centre[i], lo[i], hi[i], int(count[i])) for i, k in enumerate(names)}


def _group_accel(keys: list[str], lows: np.ndarray, highs: np.ndarray) -> dict[str, AccelCell]:
    if not keys:
        return {}
    names, inv = np.unique(np.asarray(keys), return_inverse=True)
    g = len(names)
    count = np.bincount(inv, minlength=g)
    lo = np.full((g, lows.shape[1]), np.inf)
    hi = np.full((g, lows.shape[1]), -np.inf)
    np.minimum.at(lo, inv, lows)
    np.maximum.at(hi, inv, highs)
    return {str(k): AccelCell(lo[i], hi[i], int(count[i])) for i, k in enumerate(names)}


def _stack(takes: list[LabelledTake]):
    """Group takes of equal frame count so smoothing runs once per group (B, n, 7)."""
    groups: dict[int, list[int]] = {}
    for i, t in enumerate(takes):
        groups.setdefault(len(t.times_s), []).append(i)
    return groups


def _values_at(
    curves: np.ndarray, t0: np.ndarray, fps: np.ndarray, instants: np.ndarray
) -> np.ndarray:
    """Linear interpolation of curves (B, n, 7) at instants (B, k) s -> (B, k, 7)."""
    n = curves.shape[1]
    x = np.clip((instants - t0[:, None]) * fps[:, None], 0, n - 1)
    i0 = np.clip(np.floor(x).astype(int), 0, n - 2)
    frac = (x - i0)[..., None]
    b = np.arange(len(curves))[:, None]
    return curves[b, i0] * (1 - frac) + curves[b, i0 + 1] * frac


def extract_library(
    takes: Iterable[LabelledTake],
    speaker: str,
    speed_spm: float,
    *,
    min_count: int = DEFAULT_MIN_COUNT,
    corpus: Corpus | None = None,
    skipped: dict | None = None,
) -> VisemeLibrary:
    """Types 0–4 from labelled takes (static and VCV; word takes are not used, as in the paper).

    Parameters
    ----------
    takes : labelled takes of one speaker at one speed (manual or auto labels, never truth).
    min_count : cells backed by fewer executions are flagged ``low_count``.
    skipped : reason -> count of takes the caller left out (recorded in the library).

    Raises
    ------
    InputError
        if a take's labels do not match its sequence, or no VCV take is labelled.
    """
    corpus = corpus or load_corpus()
    takes = list(takes)
    static = [t for t in takes if t.kind == "static"]
    vcv = [t for t in takes if t.kind == "vcv"]
    for t in static + vcv:
        if len(t.instants_s) != len(t.sequence):
            raise InputError(
                f"take {t.take_id}: {len(t.instants_s)} labels for "
                f"{len(t.sequence)} visemes {' '.join(t.sequence)}; relabel it"
            )
        if t.kind == "vcv" and len(t.sequence) != 5:
            raise InputError(
                f"take {t.take_id}: a VCV take must have 5 visemes (t V C V t), "
                f"has {' '.join(t.sequence)}"
            )
    if not vcv:
        raise InputError(
            "no labelled VCV takes: run 'toolkit labels auto' first (or import manual labels)"
        )
    fps = float(np.median([1.0 / np.median(np.diff(t.times_s)) for t in vcv[:50]]))
    cells: dict[str, dict] = {t: {} for t in TYPES}

    # Type 0: held visemes
    keys0, vals0, lo0, hi0 = [], [], [], []
    for t in static:
        mid = t.instants_s[0]
        sel = np.abs(t.times_s - mid) <= STATIC_PLATEAU_S / 2
        if sel.sum() < 3:
            sel = np.argsort(np.abs(t.times_s - mid))[:3]
        seg = kinematics.smooth(t.pcs, fps)[sel]
        keys0.append(t.sequence[0])
        vals0.append(seg.mean(axis=0))
        lo0.append(seg.min(axis=0))
        hi0.append(seg.max(axis=0))
    if keys0:
        g = _group(keys0, np.array(vals0))
        # a held viseme's range is its plateau's spread (pooled over repeated holds)
        lo_g = _group(keys0, np.array(lo0))
        hi_g = _group(keys0, np.array(hi0))
        cells["type0"] = {
            k: Cell(c.centre, lo_g[k].lower, hi_g[k].upper, c.count) for k, c in g.items()
        }

    # VCV values at the instants and accelerations over the segments, per frame-count group
    items, values, acc_lo, acc_hi = [], [], [], []
    for idx in _stack(vcv).values():
        group = [vcv[i] for i in idx]
        pcs = np.stack([t.pcs for t in group])
        t0 = np.array([t.times_s[0] for t in group])
        f = np.array([1.0 / np.median(np.diff(t.times_s)) for t in group])
        inst = np.stack([np.asarray(t.instants_s, float) for t in group])  # (B, 5)
        values.append(_values_at(kinematics.smooth(pcs, fps), t0, f, inst))
        acc = kinematics.smooth(pcs, fps, deriv=2)  # (B, n, 7)
        times = np.stack([t.times_s for t in group])  # (B, n)
        lo = np.empty((len(group), 4, N_PCS))
        hi = np.empty_like(lo)
        for s in range(4):
            # frames between the two instants, widened by half a frame so one always counts
            half = 0.5 / f[:, None]
            m = (times >= inst[:, s, None] - half) & (times <= inst[:, s + 1, None] + half)
            lo[:, s] = np.where(m[..., None], acc, np.inf).min(axis=1)
            hi[:, s] = np.where(m[..., None], acc, -np.inf).max(axis=1)
        acc_lo.append(lo)
        acc_hi.append(hi)
        items += [t for t in group]
    values = np.concatenate(values)  # (m, 5, 7)
    acc_lo = np.concatenate(acc_lo)
    acc_hi = np.concatenate(acc_hi)

    names = [t.item if t.item else "".join(t.sequence[1:4]) for t in items]
    seqs = [t.sequence for t in items]
    k1, k2, k3, rows = [], [], [], []
    for name, seq, v in zip(names, seqs, values):
        for p, pos in enumerate(POSITIONS):
            carrier = pos in ("t1", "t2")
            vis = seq[p]
            k1.append("carrier" if carrier else vis)
            if carrier:
                k2.append(f"carrier:{pos}")
            elif corpus.visemes[vis].is_vowel:
                k2.append(f"{vis}:{pos}")
            else:
                k2.append(vis)
            k3.append(f"{name}:{pos}")
        rows.append(v)
    flat = np.concatenate(rows) if rows else np.empty((0, N_PCS))
    cells["type1"] = _group(k1, flat)
    cells["type2"] = _group(k2, flat)
    cells["type3"] = _group(k3, flat)
    k4 = [f"{name}:{s}" for name in names for s in SEGMENTS]
    cells["type4"] = _group_accel(k4, acc_lo.reshape(-1, N_PCS), acc_hi.reshape(-1, N_PCS))

    sources: dict[str, int] = {}
    for t in static + vcv:
        sources[t.label_source] = sources.get(t.label_source, 0) + 1
    return VisemeLibrary(
        speaker=speaker,
        speed_spm=float(speed_spm),
        cells=cells,
        min_count=int(min_count),
        fps=fps,
        label_sources=sources,
        takes_used=len(static) + len(vcv),
        takes_skipped=dict(skipped or {}),
    )
