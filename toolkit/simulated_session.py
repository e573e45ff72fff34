"""Writing a simulated session (:mod:`simulators.corpus`) as the two files a recording gives: a
raw session file (takes, beats, prompts) and an analysis file (measured PC curves, ground truth).

The session is taken as it comes (its attributes are read), so the toolkit does not import the
simulators.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from visemecap import __version__
from visemecap.atomic import atomic_path
from visemecap.errors import InputError
from visemecap.rig.session_file import FinishedTake, RawSessionWriter, SessionMetadata
from visemecap.rig.session_file.lock import SessionLock
from visemecap.toolkit.analysis_file import (
    AnalysisFile,
    AnalysisMetadata,
    Labels,
    TakeCurves,
    TruthCurves,
)


def session_paths(out: Path, speaker: str, speed_spm: int) -> tuple[Path, Path]:
    """The raw session and analysis file paths of one simulated speaker and speed in ``out``."""
    stem = f"{speaker}-{speed_spm}spm"
    return out / f"{stem}.h5", out / f"{stem}.analysis.h5"


def raw_metadata(session) -> SessionMetadata:
    """The raw session file's metadata of a simulated session (its config: the simulation's
    settings)."""
    config = (
        f"# simulated session\nspeaker = \"{session.speaker}\"\n"
        f"speed_spm = {session.speed_spm}\nseed = {session.seed}\n"
        f"noise_mm = {session.noise_mm}\nfps = {session.fps}\n"
        f"generator = \"{session.generator}\"\n"
    )
    return SessionMetadata(
        session_id=f"sim-{session.speaker}-{session.speed_spm}-seed{session.seed}",
        speaker=session.speaker,
        speed_spm=session.speed_spm,
        rig_config_toml=config,
        software_version=__version__,
        simulated=True,
    )


def finished_takes(session) -> list[FinishedTake]:
    """The session's takes as the raw session file records them: each complete, from its
    start to its end on the session's host clock."""
    return [
        FinishedTake(
            take.take_start(session.host_ns(take.start_s)), "complete", session.host_ns(take.end_s)
        )
        for take in session.takes
    ]


def write_session(session, out: Path) -> tuple[Path, Path]:
    """Write a simulated session as a raw session file and an analysis file in ``out``.

    Parameters
    ----------
    session : :class:`simulators.corpus.SimulatedSession`
    out : folder (created)

    Returns
    -------
    (raw session path, analysis file path). Refuses to overwrite either (InputError); an
    error or a crash while writing leaves neither.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    raw_path, ana_path = session_paths(out, session.speaker, session.speed_spm)
    for path in (raw_path, ana_path):
        if path.exists():
            raise InputError(
                f"{path} exists; raw sessions are never overwritten: choose another "
                f"--out folder or remove the old files"
            )
    # the raw file under a temporary name, put in place once the analysis file (which commits
    # itself atomically) is written: an error or a crash half-way leaves neither, where a rerun
    # would otherwise refuse the half-written pair
    with atomic_path(raw_path, overwrite=False, fsync=False) as raw_tmp:
        raw_tmp.unlink()  # the writer creates its file and refuses an existing one
        # the final name's lock, so no lock file is left beside the temporary name
        write_raw_session(session, raw_tmp, lock=SessionLock.acquire(raw_path))
        write_analysis_file(session, ana_path, raw_path.name)
    return raw_path, ana_path


def write_raw_session(
    session, path: Path, *, take_by_take: bool = False, lock: SessionLock | None = None
) -> None:
    """Write a simulated session's raw session file (beats and takes) at ``path`` (refused
    when it exists). Its takes are whole already, so they are written in one batch
    (``write_finished_takes``); ``take_by_take``: begun and ended one by one, as the rig
    writes them (the same file; a benchmark's baseline). ``lock``: the session lock to write
    under (by default the one of ``path``), released when the file is closed."""
    wrapped, unwrapped = session.beat_device_us()
    beat_ns = session.beat_host_ns()
    with RawSessionWriter.create(path, raw_metadata(session), lock=lock) as w:
        w.append_beats(np.arange(len(beat_ns)), wrapped, unwrapped, beat_ns)
        takes = finished_takes(session)
        if not take_by_take:
            w.write_finished_takes(takes)
            return
        for t in takes:
            w.begin_take(t.start)
            w.end_take(t.start.take_id, t.status, t.end_ns)


def write_analysis_file(session, path: Path, raw_name: str, *, fsync: bool = False) -> None:
    """Write a simulated session's analysis file at ``path`` (refused when it exists): each
    take's measured curves, ground truth and truth labels; ``raw_name`` is the raw session
    file's name beside it. Not fsynced unless ``fsync``, as the simulated raw file beside it
    is not (both are regenerated from the seed: forcing one of the pair to the disk would
    guard nothing)."""
    ameta = AnalysisMetadata(
        raw_session_path=str(raw_name),
        raw_session_id=raw_metadata(session).session_id,
        speaker=session.speaker,
        speed_spm=session.speed_spm,
        simulated=True,
        face_model="visemecap-default-1",
        software_version=__version__,
    )
    with AnalysisFile.create(path, ameta, fsync=fsync) as a:
        for take in session.takes:
            u = take.utterance
            a.write_take(
                TakeCurves(
                    take.take_id,
                    take.item,
                    take.kind,
                    take.repetition,
                    take.speed_spm,
                    take.sequence,
                    u.times_s,
                    take.measured_pcs,
                    None,
                    None,
                    {"simulated": True},
                    start_ns=session.host_ns(take.start_s),
                )
            )
            a.write_truth(take.take_id, TruthCurves(u.times_s, u.pcs, u.targets_pc))
            # Truth confidence 1 = visibly produced (a speed minimum in the curve), 0 = the
            # curve passes through without one and the instant is only the scheduled one.
            a.write_labels(
                take.take_id,
                Labels(list(take.sequence), u.instants_s, "truth", u.visible.astype(float)),
            )
