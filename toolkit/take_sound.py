"""Each take's sound as a WAV file, beside the toolkit's other per-take outputs.

Sound is in the raw session (``/audio``); an analysis file names its raw session, so both can
be given. WAV time 0 is the take's start, as in the TextGrids and CSVs of the same take.
"""

from __future__ import annotations

from pathlib import Path

from visemecap.errors import InputError
from visemecap.file_kinds import ANALYSIS_FORMAT, file_format
from visemecap.outputs import check_outputs, take_file
from visemecap.rig.audio.take_audio import take_audio, write_wav
from visemecap.rig.session_file import RawSession

SUFFIX = ".wav"


def raw_session_of(path) -> Path:
    """The raw session holding the sound of ``path`` (a raw session or an analysis file)."""
    path = Path(path)
    if file_format(path) != ANALYSIS_FORMAT:
        return path
    from visemecap.toolkit.analysis_file import AnalysisFile

    with AnalysisFile.open(path) as a:
        raw = Path(a.metadata.raw_session_path)
    if not raw.is_absolute() and not raw.exists():
        raw = path.parent / raw
    if not raw.exists():
        raise InputError(
            f"{path}: its raw session {a.metadata.raw_session_path} is not there; the sound is "
            "in the raw session: give that file instead"
        )
    return raw


def has_sound(raw_path) -> bool:
    """The raw session was recorded with a microphone."""
    with RawSession.open(raw_path) as s:
        return s.audio is not None


def write_take_wavs(raw_path, folder: Path, takes=None, *, force: bool = False) -> list[Path]:
    """Write ``folder/<take_id>.wav`` for every take (or those in ``takes``) of a raw session.

    Raises
    ------
    InputError
        The session has no sound, a take is unknown, or a WAV exists (without ``force``).
    """
    folder = Path(folder)
    with RawSession.open(raw_path) as s:
        if s.audio is None:
            raise InputError(
                f"{raw_path}: recorded without audio ([audio] device was off); no WAV to write"
            )
        ids = [t.take_id for t in s.takes] if takes is None else list(takes)
        for t in ids:
            s.take(t)  # InputError naming an unknown take
        folder.mkdir(parents=True, exist_ok=True)
        paths = [take_file(folder, t, SUFFIX) for t in ids]
        for p in paths:
            check_outputs({"--out": p}, (raw_path,), force=force)
        for t, p in zip(ids, paths):
            write_wav(p, take_audio(s, t))
    return paths
