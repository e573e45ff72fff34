"""What ``toolkit synth`` hands to animators: Rhubarb mouth cues of the targets, the marker
trajectories of the face model driven by the curve (C3D, head-fixed Z-up) and the face mesh
animated by it (glTF 2.0 morph targets). The curve is sampled at ``--fps``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from visemecap.errors import InputError

OPTIONS = ("cues", "c3d", "gltf")


def add_arguments(group) -> None:
    """The options of these outputs, in ``toolkit synth``'s output group."""
    group.add_argument(
        "--cues",
        type=Path,
        metavar="FILE",
        help="Rhubarb Lip Sync mouth cues (shapes A-H, X) of the targets' visemes",
    )
    group.add_argument(
        "--format",
        choices=("rhubarb-tsv", "rhubarb-json"),
        help="format of --cues (default: rhubarb-json for a .json file, else rhubarb-tsv)",
    )
    group.add_argument(
        "--c3d",
        type=Path,
        metavar="FILE",
        help="marker trajectories of the face model driven by the curve (--library), "
        "head-fixed Z-up, the target instants as events",
    )
    group.add_argument(
        "--gltf",
        type=Path,
        metavar="FILE",
        help="the face mesh animated by the curve (--library): .glb or .gltf, one morph "
        "target per PC and their weights over time",
    )


def outputs(args) -> dict[str, Path | None]:
    """Option name -> path, for the output checks."""
    return {f"--{o}": getattr(args, o) for o in OPTIONS}


def check(args, targets) -> None:
    """Refuse what cannot be made, before solving: face outputs need the 7 PCs of --library,
    cues the targets' viseme names."""
    from visemecap.face_model import N_PCS

    face = [f"--{o}" for o in ("c3d", "gltf") if getattr(args, o) is not None]
    if args.cues is not None and not targets.labels:
        raise InputError("--cues needs viseme names: --library, or a label column in --targets")
    if face and targets.n_pcs != N_PCS:
        raise InputError(
            f"{' and '.join(face)} drive the face model, which needs all {N_PCS} PCs "
            f"(--library); --targets gives one curve"
        )
    if args.format and args.cues is None:
        raise InputError("--format is the format of --cues; give --cues FILE")
    if args.gltf is not None and args.gltf.suffix.lower() not in (".glb", ".gltf"):
        raise InputError(f"--gltf {args.gltf}: a glTF file ends in .glb or .gltf")


def write(args, result, write_through) -> None:
    """Write the requested outputs of a synthesis ``result``; ``write_through(path)`` is the
    command's context manager giving a temporary path that replaces ``path`` when done."""
    if not any(getattr(args, o) is not None for o in OPTIONS):
        return
    tg = result.targets
    t0, t1 = result.domain_s
    if args.cues is not None:
        from visemecap.toolkit.mouth_cues import FORMATS, cues_from_instants

        fmt = args.format or (
            "rhubarb-json" if args.cues.suffix.lower() == ".json" else "rhubarb-tsv"
        )
        cues = cues_from_instants(tg.labels, np.asarray(tg.times_s) - t0, t1 - t0)
        text = FORMATS[fmt][1](cues, t1 - t0)
        with write_through(args.cues) as tmp:
            tmp.write_text(text)
    if args.c3d is None and args.gltf is None:
        return
    from visemecap.face_model import load_default_face_model

    model = load_default_face_model()
    t = np.arange(t0, t1 + 0.5 / args.fps, 1.0 / args.fps)
    pcs = result.evaluate(t)
    if args.c3d is not None:
        from visemecap.toolkit.reconstruction.exports import C3DEvent, write_c3d
        from visemecap.toolkit.reconstruction.head_frame import MODEL_FRAME

        labels = tg.labels or ("",) * len(tg.times_s)
        events = [
            C3DEvent(v, float(s) - t0, "viseme target instant")
            for v, s in zip(labels, np.asarray(tg.times_s).tolist())
        ]
        markers = MODEL_FRAME.apply(model.markers_from_pcs(pcs))
        with write_through(args.c3d) as tmp:
            write_c3d(
                tmp,
                markers,
                list(model.marker_names),
                args.fps,
                events=events,
                axes=MODEL_FRAME.axes,
                screen=MODEL_FRAME.screen,
            )
    if args.gltf is not None:
        from visemecap.toolkit.face_animation import write_face_gltf

        with write_through(args.gltf) as tmp:
            binary = args.gltf.suffix.lower() == ".glb"
            write_face_gltf(tmp, model, t, pcs, "synthesised", binary=binary)
