"""``toolkit reconstruct``: a raw session's 2D tracks -> 3D markers -> PC curves, written to an
analysis file beside it (the raw file is only ever opened read-only)."""

from __future__ import annotations

from pathlib import Path

from visemecap import __version__
from visemecap.errors import InputError
from visemecap.outputs import check_outputs, make_output_folder, take_file
from visemecap.progress import add_quiet_option, progress


def register(sub) -> None:
    p = sub.add_parser(
        "reconstruct",
        description="Reconstruct every complete take of a raw session: resample the second "
        "camera at the first camera's frame times (using the LED sync offsets), "
        "triangulate with the calibration, reject points above the reprojection "
        "threshold, fill short gaps, remove head motion (Kabsch on the rigid-head "
        "markers) and map the markers onto the face model's 7 PCs. The speaker's "
        "neutral face comes from the static NEUTRAL take (or, without one, from the "
        "first 0.2 s of the first take, where the speaker is at rest).",
    )
    p.add_argument("session", type=Path, help="raw session file (.h5)")
    p.add_argument("--calibration", required=True, type=Path, help="camera model TOML")
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        help="analysis file to create (.h5); an existing one is replaced only with --force",
    )
    p.add_argument(
        "--face-model",
        default="default",
        help="'default' or a folder with neutral.obj, pose OBJs and markers.toml",
    )
    p.add_argument(
        "--max-reprojection",
        type=float,
        default=2.0,
        metavar="PX",
        help="reject points whose RMS reprojection error exceeds this (default 2 px)",
    )
    p.add_argument(
        "--max-gap",
        type=int,
        default=10,
        metavar="FRAMES",
        help="fill gaps up to this many frames (default 10); longer gaps stay missing",
    )
    p.add_argument(
        "--lowpass",
        type=float,
        default=None,
        metavar="HZ",
        help="zero-phase low-pass cut-off for the 3D markers (default: none)",
    )
    p.add_argument(
        "--mapping",
        choices=("lsq", "mesh"),
        default="lsq",
        help="PC fit: least squares on the mapped markers (default) or the paper's "
        "mesh spreading + projection",
    )
    p.add_argument(
        "--c3d",
        type=Path,
        default=None,
        metavar="DIR",
        help="also export each take's 3D markers as DIR/<take>.c3d (head-fixed, X the "
        "speaker's left, Y backwards, Z up; triangulation residuals)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace --out if it is an existing analysis file (never the session, never a "
        "raw session or another kind of file)",
    )
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from visemecap.calibration.model import load_camera_model
    from visemecap.face_model import load_face_model
    from visemecap.rig.session_file import RawSession
    from visemecap.toolkit.analysis_file import AnalysisFile, AnalysisMetadata, TakeCurves
    from visemecap.toolkit.reconstruction.exports import write_c3d
    from visemecap.toolkit.reconstruction.head_frame import fit_head_frame
    from visemecap.toolkit.reconstruction.mapping import FaceMapping
    from visemecap.toolkit.reconstruction.pipeline import (
        CameraTracks,
        ReconstructionSettings,
        head_reference,
        map_take,
        marker_indices,
        triangulate_take,
    )

    check_outputs({"--out": args.out}, (args.session, args.calibration), force=args.force)
    if args.c3d is not None:
        make_output_folder(args.c3d, "--c3d")
    rig = load_camera_model(args.calibration)
    model = load_face_model(args.face_model)
    settings = ReconstructionSettings(
        max_reprojection_px=args.max_reprojection,
        max_gap_frames=args.max_gap,
        lowpass_hz=args.lowpass,
        mapping=args.mapping,
    )
    with RawSession.open(args.session) as raw:
        cams = _match_cameras(raw, rig, args)
        takes = [t for t in raw.takes if t.status == "complete"]
        if not takes:
            raise InputError(
                f"{args.session}: no complete takes to reconstruct ({len(raw.takes)} takes in all)"
            )
        names = list(raw.cameras[cams[0]].marker_names)
        mesh_idx, rigid_idx = marker_indices(names, model)

        def tracks(take_id):
            out = []
            for cam in cams:
                ft = raw.take_frames(take_id, cam)
                info = raw.cameras[cam]
                out.append(
                    CameraTracks(
                        ft.host_ns, ft.markers2d.astype(float), info.latency_ns, info.nominal_fps
                    )
                )
            return tuple(out)

        # The neutral reference: the static NEUTRAL take, else the first take's first 0.2 s.
        neutral = next((t for t in takes if t.kind == "static" and t.item == "NEUTRAL"), None)
        ref_take = neutral or takes[0]
        ref_points = triangulate_take(rig, tracks(ref_take.take_id), settings)
        if neutral is None:
            keep = ref_points.times_ns < ref_points.times_ns[0] + 200_000_000
            ref_pts = ref_points.points[keep]
        else:
            ref_pts = ref_points.points
        reference = head_reference(ref_pts, rigid_idx, mesh_idx)
        mapping = FaceMapping.fit(model, reference.neutral_mesh_markers, method=settings.mapping)

        meta = AnalysisMetadata(
            raw_session_path=str(Path(args.session).resolve()),
            raw_session_id=raw.metadata.session_id,
            speaker=raw.metadata.speaker,
            speed_spm=raw.metadata.speed_spm,
            simulated=raw.metadata.simulated,
            face_model=model.name,
            software_version=__version__,
        )
        summary = {"takes": 0, "flagged": [], "rejected": 0, "filled": 0, "left": 0}
        summary["sync"] = [(c, raw.cameras[c].latency_ns, raw.cameras[c].spread_ns) for c in cams]
        with AnalysisFile.create(args.out, meta, overwrite=args.force) as ana:
            for take in progress(takes, desc="reconstructing", unit="take", quiet=args.quiet):
                try:
                    pts = triangulate_take(rig, tracks(take.take_id), settings)
                except InputError as exc:
                    summary["flagged"].append(f"{take.take_id}: {exc}")
                    continue
                res = map_take(pts, reference, mapping, mesh_idx, rigid_idx)
                q = res.quality
                q["marker_names"] = names
                if q["frames_without_pcs"] > 0.5 * q["frames"]:
                    summary["flagged"].append(
                        f"{take.take_id}: no PCs in {q['frames_without_pcs']} of "
                        f"{q['frames']} frames"
                    )
                    q["flagged"] = "most frames without PCs"
                times_s = (res.times_ns - take.start_ns) * 1e-9
                ana.write_take(
                    TakeCurves(
                        take.take_id,
                        take.item,
                        take.kind,
                        take.repetition,
                        take.speed_spm,
                        tuple(take.sequence),
                        times_s,
                        res.pcs,
                        res.markers3d,
                        res.head_pose,
                        q,
                        start_ns=take.start_ns,
                        marker_names=tuple(names),
                        marker_residual_mm=res.residual_mm,
                    )
                )
                if args.c3d:
                    frame = fit_head_frame(res.markers3d, names, model)
                    write_c3d(
                        take_file(args.c3d, take.take_id, ".c3d"),
                        frame.apply(res.markers3d),
                        names,
                        raw.cameras[cams[0]].nominal_fps,
                        residual_mm=res.residual_mm,
                        axes=frame.axes,
                        screen=frame.screen,
                    )
                summary["takes"] += 1
                summary["rejected"] += q["points_rejected_reprojection"]
                summary["filled"] += q["cleaning"]["gap_samples_filled"]
                summary["left"] += q["cleaning"]["gap_samples_left"]
    print(f"reconstructed {summary['takes']} of {len(takes)} complete takes -> {args.out}")
    for cam, lat, spread in summary["sync"]:
        print(
            f"  {cam}: LED sync latency {lat / 1e6:+.3f} ms (spread {spread / 1e6:.3f} ms) "
            "subtracted from its frame times"
            if lat is not None
            else f"  {cam}: no LED sync check in the session: frame times used as stamped"
        )
    print(
        f"  points rejected (reprojection > {settings.max_reprojection_px} px): "
        f"{summary['rejected']}"
    )
    print(
        f"  samples filled (gaps <= {settings.max_gap_frames} frames): {summary['filled']}; "
        f"left missing (longer gaps): {summary['left']}"
    )
    for line in summary["flagged"]:
        print(f"  flagged: {line}")
    return 0


def _match_cameras(raw, rig, args) -> list[str]:
    """The session's two cameras in the calibration's order, checked for size."""
    session_cams = list(raw.cameras)
    if len(session_cams) != 2:
        raise InputError(
            f"{args.session}: {len(session_cams)} camera(s) recorded; reconstruction needs two"
        )
    if len(rig) != 2:
        raise InputError(f"{args.calibration}: {len(rig)} camera(s); reconstruction needs a pair")
    names = [c.name for c in rig.cameras]
    order = names if set(names) == set(session_cams) else session_cams
    for cam_name, model_cam in zip(order, rig.cameras):
        info = raw.cameras[cam_name]
        if tuple(model_cam.size) != (info.width, info.height):
            raise InputError(
                f"calibration camera '{model_cam.name}' is {model_cam.size[0]}x{model_cam.size[1]} "
                f"but session camera '{cam_name}' recorded {info.width}x{info.height}: calibrate "
                f"at the recording resolution"
            )
    return order
