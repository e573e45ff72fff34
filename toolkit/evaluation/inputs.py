"""Reading what the evaluation needs from an analysis file: the takes' recorded curves, their
labels (manual over automatic, never the simulator's truth), the viseme library, and the
speaker's data-driven gamma.

An analysis file without labels or without a library is refused with the command to run.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from visemecap.errors import InputError
from visemecap.face_model import N_PCS
from visemecap.toolkit.analysis_file import AnalysisFile
from visemecap.toolkit.extraction.library import LabelledTake, VisemeLibrary
from visemecap.toolkit.synthesis.gamma import acceleration

LABEL_PREFERENCE = ("manual", "auto")


@dataclass
class Session:
    """One analysis file (one speaker at one speed), ready to evaluate.

    ``takes`` holds every labelled take with all 7 PCs (static, vcv and word kinds);
    ``unlabelled`` counts the takes without labels; ``gamma`` (7,) is the
    ``gamma_percentile`` of |S''| of the VCV curves per PC (NaN for PCs not asked for).
    """

    path: Path
    speaker: str
    speed_spm: float
    simulated: bool
    software_version: str
    library: VisemeLibrary
    takes: list[LabelledTake]
    gamma: np.ndarray
    gamma_percentile: float
    unlabelled: dict = field(default_factory=dict)  # kind -> count
    label_sources: dict = field(default_factory=dict)  # source -> count

    @property
    def label(self) -> str:
        return f"{self.speaker} {self.speed_spm:g} spm"

    def of_kind(self, kind: str) -> list[LabelledTake]:
        return [t for t in self.takes if t.kind == kind]


def load_session(path, pcs=tuple(range(N_PCS)), gamma_percentile: float = 95.0) -> Session:
    """Read an analysis file for evaluation; the data-driven gamma is computed for the PCs
    ``pcs`` (0-based; NaN for the others).

    Raises
    ------
    InputError
        missing or damaged file; no labels (run ``toolkit labels auto``); no viseme library (run
        ``toolkit extract``); a library of another speed than the file's takes.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such analysis file")
    with AnalysisFile.open(path, "r") as a:
        meta = a.metadata
        curves = list(a.iter_takes())
        if not curves:
            raise InputError(
                f"{path}: the analysis file has no takes (PC curves); reconstruct or "
                f"simulate a session first"
            )
        labels = dict(a.iter_labels(prefer=LABEL_PREFERENCE))
        if not labels:
            raise InputError(
                f"{path}: no takes are labelled (manual or automatic labels); run "
                f"'toolkit labels auto {path}' first (then 'toolkit extract {path}')"
            )
        lib_doc = a.read_library()
        if lib_doc is None:
            raise InputError(
                f"{path}: the analysis file has no viseme library; run "
                f"'toolkit extract {path}' first"
            )
        software = a.software_version
    library = VisemeLibrary.from_dict(lib_doc)
    speeds = {float(c.speed_spm) for c in curves if c.kind == "vcv"}
    speed = (
        float(meta.speed_spm)
        if meta.speed_spm is not None
        else (speeds.pop() if len(speeds) == 1 else library.speed_spm)
    )
    if abs(library.speed_spm - speed) > 1e-9:
        raise InputError(
            f"{path}: its viseme library is of {library.speed_spm:g} spm but its takes "
            f"are at {speed:g} spm; re-run 'toolkit extract {path}'"
        )
    takes, unlabelled, sources = [], {}, {}
    for c in curves:
        lab = labels.get(c.take_id)
        if lab is None:
            unlabelled[c.kind] = unlabelled.get(c.kind, 0) + 1
            continue
        sources[lab.source] = sources.get(lab.source, 0) + 1
        takes.append(LabelledTake.of(c, lab, int(c.repetition)))
    vcv_curves = [c for c in curves if c.kind == "vcv"]
    if not vcv_curves:
        raise InputError(f"{path}: no VCV takes to evaluate")
    gamma = np.full(7, np.nan)
    gamma[list(pcs)] = data_gamma(vcv_curves, list(pcs), gamma_percentile)
    return Session(
        path,
        meta.speaker,
        speed,
        bool(meta.simulated),
        software,
        library,
        takes,
        gamma,
        gamma_percentile,
        unlabelled,
        sources,
    )


def data_gamma(curves, pcs: list[int], percentile: float = 95.0) -> np.ndarray:
    """``toolkit.synthesis.gamma_from_curves`` of the curves' PCs ``pcs``, computed on stacks of
    equally long curves (one Savitzky–Golay call per stack instead of per take); the same
    numbers (the filter works along time, column by column; the percentile is pooled).

    Returns (len(pcs),) units/s².
    """
    groups: dict[tuple, list] = {}
    for c in curves:
        key = (len(c.times_s), float(c.times_s[0]), float(np.median(np.diff(c.times_s))))
        groups.setdefault(key, []).append(c)
    pooled = []
    for group in groups.values():
        values = np.concatenate([c.pcs[:, pcs] for c in group], axis=1)  # (n, takes * pcs)
        acc = np.abs(acceleration(np.asarray(group[0].times_s, float), values))
        pooled.append(acc.reshape(len(values), len(group), len(pcs)).reshape(-1, len(pcs)))
    if not pooled:
        raise InputError("no VCV curves to estimate gamma from")
    return np.percentile(np.vstack(pooled), percentile, axis=0)


def select_pcs(take: LabelledTake, pcs: tuple[int, ...]) -> LabelledTake:
    """The take with only the evaluated PCs' columns (what is sent to a worker)."""
    return replace(take, pcs=np.ascontiguousarray(take.pcs[:, list(pcs)]))


def store_results(path, results, settings: dict) -> list[str]:
    """Write evaluation results into an analysis file as tables ``evaluation/<set>`` (one per
    set of this file's speaker and speed; columns as in ``rms.csv`` plus status and gamma).
    The file is updated the analysis file's way (a new version renamed over the old one).
    Returns the table names."""
    from .experiments import STORED_COLUMNS  # loads the DTW library: only when storing

    names = []
    with AnalysisFile.open(path, "r+", stage="evaluate") as a:
        for r in results:
            cols = {k: r.columns[k] for k in STORED_COLUMNS}
            a.write_evaluation(
                r.set,
                cols,
                {
                    "settings": settings,
                    "library": r.library,
                    "speaker": r.speaker,
                    "speed_spm": r.speed_spm,
                },
            )
            names.append(r.set)
    return names
