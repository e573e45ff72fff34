"""``make demo``: the whole chain on virtual devices, end to end, printing where the output is.

Run as ``python -m toolkit.demo --out DIR``. Each step is the command a user would type
(printed before it runs, then run in this process), so the demo doubles as a worked example:

1. calibration: board views rendered through the simulated rig's true cameras
   (``python -m toolkit.demo --board-views DIR``), then ``toolkit calibration solve``;
2. a short real-time recording with ``rig record --config sim-prompted --no-prompt``: the static
   visemes, a few VCV items and the words' first items, said by the prompted virtual speaker on
   the virtual metronome's beats;
3. ``toolkit reconstruct`` (with ``--c3d``: the 3D markers of every take as C3D);
4. ``toolkit labels auto``, ``toolkit labels export`` (a TextGrid and the WAV of every take,
   for Praat) and ``toolkit extract`` of the recorded session;
5. the paper's corpora simulated (``toolkit simulate-corpus``, both speakers at both speeds),
   labelled and extracted, and ``toolkit synth`` of one word with a corpus library;
6. ``toolkit evaluate`` of the corpora;
7. how close the recording came to the virtual speaker's truth, and where everything is.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import numpy as np

SPEAKERS = ("female", "male")
SPEEDS = (100, 200)
RECORD_SPEED = 200
WORD = "JiBeKiRoNa"
BOARD = "aprilgrid_6x5_30mm"


def _step(title: str, prog: str, argv: list[str]) -> None:
    from visemecap.rig.cli import main as rig_main
    from visemecap.toolkit.cli import main as toolkit_main

    print(f"\n== {title}\n$ {prog} {shlex.join(argv)}", flush=True)
    t0 = time.perf_counter()
    if prog == "python -m toolkit.demo":
        code = main(argv)
    else:
        code = (rig_main if prog == "rig" else toolkit_main)(argv)
    if code != 0:
        print(
            f"demo: step failed with exit code {code}: {prog} {shlex.join(argv)}", file=sys.stderr
        )
        raise SystemExit(code)
    print(f"   ({time.perf_counter() - t0:.1f} s)", flush=True)


# --- the simulated calibration capture ---------------------------------------------------------


def sim_rig_in_first_camera_frame():
    """The virtual cameras' true rig (``simulators.virtual_camera.default_sim_rig``) expressed
    in its first camera's frame, as a calibration reports it."""
    import cv2

    from visemecap.calibration.model import PinholeCamera, StereoRig
    from visemecap.simulators.virtual_camera import default_sim_rig

    rig = default_sim_rig()
    inv0 = np.linalg.inv(rig.cameras[0].extrinsic)
    cams = []
    for c in rig.cameras:
        e = c.extrinsic @ inv0
        cams.append(
            PinholeCamera(
                c.name,
                c.size,
                c.matrix,
                c.distortions,
                cv2.Rodrigues(e[:3, :3])[0].ravel(),
                e[:3, 3],
            )
        )
    return StereoRig(cams, {"simulated": True})


def write_board_views(
    out: Path, n_views: int = 20, seed: int = 0, board: str = BOARD, supersample: int = 3
) -> tuple[str, str]:
    """Render ``n_views`` pairs of board views through the virtual cameras' rig and write them
    as ``out/left/NNN.png`` and ``out/right/NNN.png``; returns the two globs."""
    import cv2

    from visemecap.calibration.boards import load_board
    from visemecap.simulators.boards import BoardRenderer, RenderSettings, random_poses

    rig = sim_rig_in_first_camera_frame()
    b = load_board(board)
    rng = np.random.default_rng(seed)
    # the virtual cameras look at a face 600 mm away: hold the board about there
    poses = random_poses(
        b, rig, n_views, rng, distance_mm=(500.0, 900.0), max_tilt_deg=35.0, partial_fraction=0.2
    )
    renderer = BoardRenderer(b, rig, RenderSettings(supersample=supersample))
    for cam in rig.names:
        (out / cam).mkdir(parents=True, exist_ok=True)
    for i, pose in enumerate(poses):
        for k, cam in enumerate(rig.names):
            cv2.imwrite(str(out / cam / f"{i:03d}.png"), renderer.render(pose, k, rng))
    return str(out / rig.names[0] / "*.png"), str(out / rig.names[1] / "*.png")


# --- comparison with the prompted scene's truth -------------------------------------------------


def compare_with_truth(analysis: Path, truth_dir: Path) -> dict:
    """How close the recorded, reconstructed and labelled session is to what the prompted
    virtual speaker really did.

    Returns a dict: ``label_errors_s`` (visible visemes' |auto label - true instant|, s),
    ``pc1_rms_mm`` and ``pc1_range_mm`` per take (PC1 against the truth interpolated at the
    recovered frame times, after removing the mean offset: the reconstruction's neutral
    reference is the speaker's own face, not the model's), ``takes`` compared, ``late`` takes
    (told too late to be trusted), ``unlabelled`` takes.
    """
    from visemecap.simulators.prompted_scene import load_truth
    from visemecap.toolkit.analysis_file import AnalysisFile

    truth = load_truth(truth_dir)
    errors, rms, ranges, late, unlabelled, compared = [], {}, {}, [], [], []
    with AnalysisFile.open(analysis) as a:
        for take_id in a.takes():
            tr = truth.get(take_id)
            if tr is None:
                continue
            if tr["late"]:
                late.append(take_id)
                continue
            curves = a.read_take(take_id)
            t_ns = curves.start_ns + np.round(curves.times_s * 1e9).astype(np.int64)
            ok = (
                np.isfinite(curves.pcs[:, 0])
                & (t_ns >= tr["times_ns"][0])
                & (t_ns <= tr["times_ns"][-1])
            )
            if ok.sum() >= 10 and tr["kind"] != "static":
                true_pc1 = np.interp(t_ns[ok], tr["times_ns"], tr["pcs"][:, 0])
                d = curves.pcs[ok, 0] - true_pc1
                rms[take_id] = float(np.sqrt(np.mean((d - d.mean()) ** 2)))
                ranges[take_id] = float(np.ptp(tr["pcs"][:, 0]))
            compared.append(take_id)
            labels = a.read_labels(take_id)
            if labels is None or len(labels.times_s) != len(tr["instants_ns"]):
                unlabelled.append(take_id)
                continue
            lab_ns = curves.start_ns + np.round(np.asarray(labels.times_s) * 1e9)
            vis = np.asarray(tr["visible"], bool)
            errors.extend(np.abs(lab_ns[vis] - tr["instants_ns"][vis]) * 1e-9)
    return {
        "label_errors_s": np.array(errors),
        "pc1_rms_mm": rms,
        "pc1_range_mm": ranges,
        "takes": compared,
        "late": late,
        "unlabelled": unlabelled,
    }


def _print_truth_summary(cmp: dict, fps: float) -> None:
    e = cmp["label_errors_s"]
    print(
        f"   takes compared with the virtual speaker's truth: {len(cmp['takes'])}"
        + (f"; told too late (not compared): {', '.join(cmp['late'])}" if cmp["late"] else "")
        + (f"; not labelled: {', '.join(cmp['unlabelled'])}" if cmp["unlabelled"] else "")
    )
    if len(e):
        print(
            f"   label instants of visible visemes: median error {np.median(e) * 1e3:.1f} ms "
            f"({np.median(e) * fps:.2f} frames at {fps:g} fps), 90th percentile "
            f"{np.percentile(e, 90) * 1e3:.1f} ms, n = {len(e)}"
        )
    if cmp["pc1_rms_mm"]:
        frac = [cmp["pc1_rms_mm"][k] / cmp["pc1_range_mm"][k] for k in cmp["pc1_rms_mm"]]
        print(
            f"   PC1 curves: median RMS {np.median(list(cmp['pc1_rms_mm'].values())):.3f} mm "
            f"= {np.median(frac) * 100:.1f} % of the true PC1 range"
        )


# --- the demo ----------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m toolkit.demo",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--out", type=Path, default=Path("demo-output"), help="output folder")
    ap.add_argument(
        "--reps",
        type=int,
        default=3,
        help="repetitions per VCV item and word in the simulated corpora (default 3; "
        "the paper's corpus has 10, about 3x longer)",
    )
    ap.add_argument(
        "--board-views",
        type=Path,
        metavar="DIR",
        default=None,
        help="only render the simulated calibration views into DIR/left, DIR/right",
    )
    ap.add_argument("--views", type=int, default=20, help="calibration views (default 20)")
    args = ap.parse_args(argv)
    if args.board_views is not None:
        left, right = write_board_views(args.board_views, args.views)
        print(f"wrote {args.views} view pairs: {left} {right}")
        return 0
    t_start = time.perf_counter()
    out: Path = args.out
    if out.exists() and any(out.iterdir()):
        print(f"demo: {out} is not empty; remove it (or pass --out) to rerun", file=sys.stderr)
        return 3
    cal, rec, corpus, report = (
        out / "calibration",
        out / "recording",
        out / "corpus",
        out / "report",
    )
    session = rec / "session.h5"
    analysis = rec / "session.analysis.h5"
    calib = cal / "rig.toml"

    # 1. calibration
    _step(
        "calibration capture: board views through the virtual cameras",
        "python -m toolkit.demo",
        ["--board-views", str(cal / "views"), "--views", str(args.views)],
    )
    _step(
        "calibrate the stereo rig",
        "toolkit",
        [
            "calibration",
            "solve",
            "--board",
            BOARD,
            "--left",
            str(cal / "views" / "left" / "*.png"),
            "--right",
            str(cal / "views" / "right" / "*.png"),
            "--out",
            str(calib),
        ],
    )
    _step("calibration report", "toolkit", ["calibration", "report", str(calib)])

    # 2. a short real-time recording (the session is resumed by the second command)
    rec.mkdir(parents=True, exist_ok=True)
    common = [
        "--config",
        "sim-prompted",
        "--out",
        str(session),
        "--speaker",
        "demo",
        "--speed",
        str(RECORD_SPEED),
        "--no-prompt",
    ]
    _step(
        "record the static visemes (real time, virtual devices)",
        "rig",
        ["record", *common, "--plan", "static"],
    )
    _step(
        "resume the session: the first VCV items and words",
        "rig",
        ["record", *common, "--plan", "all", "--items", "3", "--reps", "1"],
    )
    _step("inspect the recording", "rig", ["inspect", str(session)])

    # 3.-4. reconstruct, label, extract
    _step(
        "reconstruct: 2D tracks -> 3D markers -> PC curves (and C3D)",
        "toolkit",
        [
            "reconstruct",
            str(session),
            "--calibration",
            str(calib),
            "--out",
            str(analysis),
            "--c3d",
            str(rec / "c3d"),
        ],
    )
    _step("label the recorded takes", "toolkit", ["labels", "auto", str(analysis)])
    _step(
        "the labels and the sound of every take, for Praat",
        "toolkit",
        ["labels", "export", str(analysis), "--textgrid", str(rec / "praat")],
    )
    _step(
        "extract the recorded speaker's viseme library",
        "toolkit",
        ["extract", str(analysis), "--out", str(rec / "library.json")],
    )
    cmp = compare_with_truth(analysis, Path(f"{session}.scene-truth"))
    _print_truth_summary(cmp, 60.0)

    # 5. the corpora, a word
    analyses = []
    for speaker in SPEAKERS:
        for speed in SPEEDS:
            name = f"{speaker}-{speed}spm"
            _step(
                f"simulate the corpus: {speaker} speaker at {speed} spm",
                "toolkit",
                [
                    "simulate-corpus",
                    "--speaker",
                    speaker,
                    "--speed",
                    str(speed),
                    "--out",
                    str(corpus),
                    "--reps",
                    str(args.reps),
                ],
            )
            a = corpus / f"{name}.analysis.h5"
            _step(f"label {name}", "toolkit", ["labels", "auto", str(a)])
            _step(
                f"extract {name}'s library",
                "toolkit",
                ["extract", str(a), "--out", str(corpus / f"{name}.library.json")],
            )
            analyses.append(a)
    synth_dir = out / "synth"
    synth_dir.mkdir(parents=True, exist_ok=True)
    _step(
        f"synthesise the word {WORD} (experiment 7, female speaker's library)",
        "toolkit",
        [
            "synth",
            "--library",
            str(corpus / "female-200spm.analysis.h5"),
            "--word",
            WORD,
            "--experiment",
            "7",
            "--speed",
            "200",
            "--out",
            str(synth_dir / f"{WORD}.json"),
            "--csv",
            str(synth_dir / f"{WORD}.csv"),
            "--plot",
            str(synth_dir / f"{WORD}.png"),
        ],
    )

    # 6. evaluation
    _step(
        "evaluate the 16 experiments of Table 4 and the baselines beyond it",
        "toolkit",
        ["evaluate", *map(str, analyses), "--out", str(report)],
    )

    print(f"\ndemo: done in {time.perf_counter() - t_start:.0f} s. Output is in {out.resolve()}")
    print(f"  report:            {(report / 'report.html').resolve()}  (and report.md)")
    print(f"  calibration:       {calib.resolve()}")
    print(
        f"  recorded session:  {session.resolve()}  (virtual speaker's truth: "
        f"{Path(str(session) + '.scene-truth').resolve()})"
    )
    print(f"  its analysis file: {analysis.resolve()}")
    print(f"  3D markers (C3D):  {(rec / 'c3d').resolve()}")
    print(f"  TextGrids + WAVs:  {(rec / 'praat').resolve()}")
    print(f"  synthesised word:  {(synth_dir / (WORD + '.png')).resolve()}")
    print(f"  simulated corpora: {corpus.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
