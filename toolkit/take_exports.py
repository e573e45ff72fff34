"""Per-take files from an analysis file, one per take in a folder (``toolkit export --format
c3d|rhubarb-tsv|rhubarb-json|gltf --out DIR``): motion-capture C3D of the reconstructed markers
(with the viseme instants as events), Rhubarb mouth cues of the labelled visemes and the face
mesh animated by the PC curves (glTF).

Times in every file run from the take's first frame (0 s there)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from visemecap.atomic import atomic_path
from visemecap.errors import InputError
from visemecap.face_model import FaceModel, load_default_face_model
from visemecap.frame_rate import NOMINAL_FPS
from visemecap.outputs import check_outputs, take_file
from visemecap.toolkit.analysis_file import AnalysisFile, TakeCurves

FRAMES = ("head", "camera")


def _selected(a: AnalysisFile, takes: set[str] | None) -> Iterator[TakeCurves]:
    for c in a.iter_takes():
        if takes is None or c.take_id in takes:
            yield c


def _frame_rate(times_s: np.ndarray) -> float:
    """The median frame rate of a take, Hz."""
    return 1.0 / float(np.median(np.diff(times_s))) if len(times_s) > 1 else NOMINAL_FPS


def _write(path: Path, force: bool, source: Path, write) -> None:
    """``write(tmp)`` then rename over ``path``: never over an existing file without force,
    never through a symbolic link, never onto the analysis file ``source``."""
    check_outputs({"--out": path}, (source,), force=force)
    try:
        with atomic_path(path, overwrite=force) as tmp:
            write(tmp)
    except FileExistsError:
        raise InputError(f"--out {path}: appeared meanwhile; not replaced (pass --force)") from None


def _folder(folder: Path) -> Path:
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"--out {folder}: exists and is not a folder (one file per take)")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def viseme_events(a: AnalysisFile, take: TakeCurves, prefer: tuple[str, ...]):
    """C3D events of the take's viseme instants (labels of the first source in ``prefer``),
    times from its first frame."""
    from visemecap.toolkit.reconstruction.exports import C3DEvent

    labels = a.read_labels(take.take_id, prefer=prefer)
    if labels is None or not len(take.times_s):
        return []
    t0 = float(take.times_s[0])
    return [
        C3DEvent(v, float(t) - t0, f"viseme instant ({labels.source})")
        for v, t in zip(labels.visemes, labels.times_s.tolist())
    ]


def write_markers_c3d(
    a: AnalysisFile,
    folder: Path,
    takes: set[str] | None = None,
    *,
    frame: str = "head",
    prefer: tuple[str, ...] = ("manual", "auto"),
    model: FaceModel | None = None,
    force: bool = False,
) -> int:
    """One ``<take>.c3d`` per take with 3D markers: head-fixed Z-up (``frame="head"``, see
    :mod:`visemecap.toolkit.reconstruction.head_frame`) or as reconstructed (``"camera"``);
    triangulation residuals; the viseme instants as events. Returns the number written."""
    from visemecap.toolkit.reconstruction.exports import write_c3d
    from visemecap.toolkit.reconstruction.head_frame import CAMERA_FRAME, fit_head_frame

    if frame not in FRAMES:
        raise InputError(f"--frame must be one of {', '.join(FRAMES)}, got {frame!r}")
    if frame == "head" and model is None:
        model = _face_model_of(a, "the head-fixed frame (use --frame camera); C3D")
    folder = _folder(folder)
    n = 0
    for c in _selected(a, takes):
        if c.markers3d is None:
            continue
        names = list(c.marker_names or [f"m{j}" for j in range(c.markers3d.shape[1])])
        hf = CAMERA_FRAME if frame == "camera" else fit_head_frame(c.markers3d, names, model)
        events = viseme_events(a, c, prefer)
        _write(
            take_file(folder, c.take_id, ".c3d"),
            force,
            a.path,
            lambda tmp, c=c, names=names, hf=hf, events=events: write_c3d(
                tmp,
                hf.apply(c.markers3d),
                names,
                _frame_rate(c.times_s),
                residual_mm=c.marker_residual_mm,
                events=events,
                axes=hf.axes,
                screen=hf.screen,
            ),
        )
        n += 1
    if not n:
        raise InputError(
            f"{a.path}: no take has 3D markers; they come from `toolkit reconstruct` "
            f"(simulated corpora have PC curves only)"
        )
    return n


def write_mouth_cues(
    a: AnalysisFile,
    folder: Path,
    fmt: str,
    takes: set[str] | None = None,
    *,
    prefer: tuple[str, ...] = ("manual", "auto"),
    force: bool = False,
) -> int:
    """One ``<take>.tsv`` or ``<take>.json`` of Rhubarb mouth cues per labelled take (``fmt``
    ``rhubarb-tsv`` or ``rhubarb-json``); cues run from the take's first to its last frame."""
    from visemecap.toolkit.mouth_cues import FORMATS, cues_from_instants

    if fmt not in FORMATS:
        raise InputError(f"mouth cues: format {fmt!r}, expected one of {', '.join(FORMATS)}")
    suffix, render = FORMATS[fmt]
    folder = _folder(folder)
    n = 0
    for c in _selected(a, takes):
        labels = a.read_labels(c.take_id, prefer=prefer)
        if labels is None or not len(c.times_s):
            continue
        # times from the take's first frame, like its other exports
        t0, t1 = float(c.times_s[0]), float(c.times_s[-1])
        cues = cues_from_instants(labels.visemes, labels.times_s - t0, t1 - t0)
        text = render(cues, t1 - t0)
        _write(
            take_file(folder, c.take_id, suffix),
            force,
            a.path,
            lambda tmp, text=text: tmp.write_text(text),
        )
        n += 1
    if not n:
        raise InputError(
            f"{a.path}: no take has viseme labels of source {' or '.join(prefer)}; run "
            f"`toolkit labels auto` first (or choose --source)"
        )
    return n


def write_pcs_gltf(
    a: AnalysisFile,
    folder: Path,
    takes: set[str] | None = None,
    *,
    model: FaceModel | None = None,
    force: bool = False,
) -> int:
    """One ``<take>.glb`` per take: the face model's mesh animated by the take's PC curves
    (:mod:`visemecap.toolkit.face_animation`; frames without PCs are left out)."""
    from visemecap.toolkit.face_animation import write_face_gltf

    model = model or _face_model_of(a, "glTF")
    folder = _folder(folder)
    n = 0
    for c in _selected(a, takes):
        if not np.isfinite(c.pcs).all(axis=1).any():
            continue
        _write(
            take_file(folder, c.take_id, ".glb"),
            force,
            a.path,
            lambda tmp, c=c: write_face_gltf(tmp, model, c.times_s, c.pcs, c.take_id, binary=True),
        )
        n += 1
    if not n:
        raise InputError(f"{a.path}: no take has PC curves to animate")
    return n


def _face_model_of(a: AnalysisFile, what: str) -> FaceModel:
    """The shipped face model, when it is the one the file's PCs and markers refer to."""
    model = load_default_face_model()
    if a.metadata.face_model != model.name:
        raise InputError(
            f"{a.path}: its PCs and markers refer to face model '{a.metadata.face_model}', "
            f"not the shipped '{model.name}'; {what} export needs the shipped one"
        )
    return model
