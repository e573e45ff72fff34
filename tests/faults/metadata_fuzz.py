"""Damaged HDF5 metadata: every attribute, dataset and group of a raw session and of an
analysis file removed, retyped or reshaped in turn, and the commands that read the file run
on each damaged copy.

A case *survives* when every command exits 0 (the damage is in something it does not read or
tolerates) or 3 with a one-line ``error:`` message, prints no traceback and names no Python
class. Commands run in this process (``main(argv)``), so a traceback is an exception that
escapes ``main``.
"""

from __future__ import annotations

import contextlib
import io
import re
import shutil
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

#: what a Python exception or class looks like inside a message (KeyError, h5py.Dataset...)
_CLASS_NAME = re.compile(
    r"\b(?:[A-Z][a-z]+)+(?:Error|Exception)\b|\bvisemecap\.[a-z_.]+\.[A-Z]\w+|Traceback"
)


@dataclass(frozen=True)
class Mutation:
    """One damage: ``kind`` applied to the object or attribute at ``where``."""

    where: str  # "/path" of a group or dataset, or "/path@attr" of an attribute
    kind: str  # "delete", "retype", "reshape", "drop-field", "as-dataset", "truncate"

    def __str__(self) -> str:
        return f"{self.kind} {self.where}"

    def apply(self, f: h5py.File) -> None:
        if "@" in self.where:
            node, attr = self.where.split("@")
            attrs = f[node or "/"].attrs
            if self.kind == "delete":
                del attrs[attr]
            else:
                attrs[attr] = _other_type(attrs[attr])
            return
        obj = f[self.where]
        parent, name = obj.parent, self.where.rsplit("/", 1)[1]
        if self.kind == "delete":
            del parent[name]
        elif self.kind == "as-dataset":  # a group replaced by a dataset of that name
            del parent[name]
            parent.create_dataset(name, data=np.arange(3))
        elif self.kind == "retype":
            del parent[name]
            n = obj.shape[0] if obj.shape else 1
            data = np.array(["x"] * n, dtype=h5py.string_dtype()) if _numeric(obj) else np.arange(n)
            parent.create_dataset(name, data=data if obj.shape else data[0])
        elif self.kind == "reshape":
            data = obj[()]
            del parent[name]
            flat = np.asarray(data).reshape(-1)
            reshaped = np.stack([flat, flat], axis=-1) if flat.dtype.names is None else flat[:1]
            parent.create_dataset(name, data=reshaped)
        elif self.kind == "truncate":  # half the rows: tables of one take disagree in length
            data = obj[()]
            del parent[name]
            parent.create_dataset(name, data=data[: len(data) // 2])
        elif self.kind == "drop-field":
            data = obj[()]
            names = [n for n in data.dtype.names if n != data.dtype.names[-1]]
            del parent[name]
            parent.create_dataset(name, data=data[names])
        else:
            raise ValueError(self.kind)


def _numeric(ds: h5py.Dataset) -> bool:
    return ds.dtype.kind in "biuf" or ds.dtype.names is not None


def _other_type(value):
    """A value of another type than ``value``: text for a number, a number for text, a
    scalar for an array."""
    arr = np.asarray(value)
    if arr.ndim > 0 and arr.size != 1:
        return 7
    if arr.dtype.kind in "biuf":
        return "seven"
    return np.int64(7)


def mutations(path: Path) -> list[Mutation]:
    """Every damage of every attribute, dataset and group of the file at ``path``."""
    out: list[Mutation] = []

    def attrs_of(name: str, obj) -> None:
        for a in obj.attrs:
            out.extend(Mutation(f"{name}@{a}", k) for k in ("delete", "retype"))

    with h5py.File(path, "r") as f:
        attrs_of("", f)

        def visit(name: str, obj) -> None:
            where = f"/{name}"
            attrs_of(where, obj)
            if isinstance(obj, h5py.Group):
                out.extend(Mutation(where, k) for k in ("delete", "as-dataset"))
                return
            out.extend(Mutation(where, k) for k in ("delete", "retype", "reshape"))
            if obj.shape and obj.shape[0] > 1:
                out.append(Mutation(where, "truncate"))
            if obj.dtype.names is not None and len(obj.dtype.names) > 1:
                out.append(Mutation(where, "drop-field"))

        f.visititems(visit)
    return out


@dataclass
class Outcome:
    """What one command did on one damaged file."""

    argv: list[str]
    code: int | None  # None: an exception escaped main
    stderr: str
    traceback: str = ""

    @property
    def survived(self) -> bool:
        if self.code is None or self.code not in (0, 3):
            return False
        if _CLASS_NAME.search(self.stderr):
            return False
        return self.code == 0 or "error:" in self.stderr

    def describe(self) -> str:
        shown = self.traceback.strip().splitlines()[-1] if self.traceback else self.stderr.strip()
        return f"{' '.join(self.argv)} -> exit {self.code}: {shown[-300:]}"


def run_main(main: Callable[[list[str]], int], argv: list[str]) -> Outcome:
    """``main(argv)`` with stdout discarded and stderr captured."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's own usage errors
            code = exc.code if isinstance(exc.code, int) else 1
        except Exception:  # a traceback a user would see
            return Outcome(argv, None, err.getvalue(), traceback.format_exc())
    return Outcome(argv, code, err.getvalue())


@dataclass
class Case:
    """One damaged copy and the commands run on it."""

    file_kind: str  # "raw session", "analysis file"
    mutation: Mutation
    outcomes: list[Outcome]

    @property
    def survived(self) -> bool:
        return all(o.survived for o in self.outcomes)

    @property
    def tracebacks(self) -> int:
        return sum(o.code is None or "Traceback" in o.stderr for o in self.outcomes)


def damaged_copies(base: Path, workdir: Path) -> Iterator[tuple[Mutation, Path]]:
    """Each mutation of ``base`` applied to a fresh copy in ``workdir``."""
    for k, m in enumerate(mutations(base)):
        copy = workdir / f"{k:03d}-{base.name}"
        shutil.copyfile(base, copy)
        with h5py.File(copy, "r+") as f:
            m.apply(f)
        yield m, copy


def run_cases(
    file_kind: str,
    base: Path,
    workdir: Path,
    commands: Callable[[Path, Path], list[tuple[Callable, list[str]]]],
) -> list[Case]:
    """Every mutation of ``base``, each with ``commands(damaged_copy, out_dir)`` run on it
    (pairs of a ``main`` and its argv); the damaged copy is removed afterwards."""
    cases = []
    workdir.mkdir(parents=True, exist_ok=True)
    for m, copy in damaged_copies(base, workdir):
        out_dir = workdir / f"{copy.stem}-out"
        out_dir.mkdir()
        outcomes = [run_main(main, argv) for main, argv in commands(copy, out_dir)]
        cases.append(Case(file_kind, m, outcomes))
        copy.unlink()
        for p in copy.parent.glob(f".{copy.name}*"):  # lock files beside it
            p.unlink()
        shutil.rmtree(out_dir)
    return cases


# -- the files damaged, and the commands run on them ------------------------------------------
PERIOD_NS = 3_333_333
MARKERS = ["lip_upper", "chin", "jaw_l"]


def write_camera_session(path: Path) -> Path:
    """A raw session with two cameras (100 frames each, 3 markers), beats, events, clock-sync
    samples, an LED sync check and drops, and three takes: complete, aborted, incomplete."""
    from visemecap.rig.session_file import RawSessionWriter, SessionMetadata, TakeStart

    def take(tid, start):
        return TakeStart(tid, "taNat", "aNa", 1, 100.0, "vcv", ("D", "a", "N", "a", "D"), start)

    meta = SessionMetadata("fuzz", "female", 100.0, '[rig]\nname = "fuzz"\n', "1", True)
    with RawSessionWriter.create(path, meta) as w:
        idx = np.arange(100)
        xy = np.stack([idx[:, None] + np.arange(3.0), idx[:, None] * 0.5 + np.zeros(3)], -1)
        for cam in ("left", "right"):
            w.add_camera(cam, f"sim:{cam}", 64, 48, 300.0, MARKERS, False)
            w.append_frames(
                cam,
                idx,
                idx * PERIOD_NS,
                -np.ones(100),
                np.zeros(100, np.uint32),
                xy.astype(np.float32),
                np.zeros(100, np.float32),
            )
            w.add_drop(cam, 50, 50 * PERIOD_NS, 2, "source-gap")
            w.set_sync_offsets(cam, 1.5e6, 0.1e6)
        w.append_beats([0, 1, 2], [10, 300010, 600010], [10, 300010, 600010], [5, 3e8, 6e8])
        w.append_sync_samples([1, 2], [3, 4], [2, 3])
        w.add_event(7, "metronome-connected", "fuzz")
        w.begin_take(take("vcv-aNa-r01-a1", 0))
        w.end_take("vcv-aNa-r01-a1", "complete", 40 * PERIOD_NS)
        w.begin_take(take("vcv-aNa-r01-a2", 45 * PERIOD_NS))
        w.end_take("vcv-aNa-r01-a2", "aborted", 70 * PERIOD_NS, "fuzz")
        w.begin_take(take("vcv-aNa-r01-a3", 75 * PERIOD_NS))
    return path


def write_simulated_pair(folder: Path) -> tuple[Path, Path]:
    """A simulated raw session and its analysis file (one VCV item, one repetition, the
    static visemes), auto-labelled, with a library extracted."""
    from visemecap.toolkit.cli import main as toolkit_main

    args = ["--speaker", "female", "--speed", "100", "--items", "1", "--reps", "1"]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert toolkit_main(["simulate-corpus", *args, "--out", str(folder), "--quiet"]) == 0
        analysis = folder / "female-100spm.analysis.h5"
        assert toolkit_main(["labels", "auto", str(analysis), "--quiet"]) == 0
    return folder / "female-100spm.h5", analysis


def write_crafted_take_id(analysis: Path, path: Path) -> Path:
    """A copy of ``analysis`` at ``path`` whose first take is named ``../../x`` in every table
    that names takes (a take id that would write outside an output folder)."""
    path.write_bytes(analysis.read_bytes())
    with h5py.File(path, "r+") as f:
        for name in ("takes", "curves/index", "labels/auto/index", "labels/truth/index"):
            rows = f[name][()]
            rows["take_id"][0] = b"../../x"
            f[name][...] = rows
    return path


def raw_commands(raw: Path, out: Path):
    """What reads a raw session: inspect (text, and JSON through `toolkit inspect`), export
    of beats and of 2D markers (which reads the takes and every camera's frames)."""
    from visemecap.rig.cli import main as rig
    from visemecap.toolkit.cli import main as toolkit

    f = str(raw)
    return [
        (rig, ["inspect", f, "--takes"]),
        (toolkit, ["inspect", f, "--json", "--takes"]),
        (rig, ["export", f, "--what", "beats", "--out", str(out / "b.csv")]),
        (rig, ["export", f, "--what", "markers2d", "--out", str(out / "m.csv")]),
    ]


def analysis_commands(analysis: Path, out: Path, quick: bool = False):
    """What reads an analysis file: inspect, export of PCs and labels, auto labelling,
    TextGrid export."""
    from visemecap.toolkit.cli import main as toolkit

    f = str(analysis)
    labels_csv = str(out / "l.csv")
    commands = [
        (toolkit, ["inspect", f, "--takes"]),
        (toolkit, ["export", f, "--what", "pcs", "--out", str(out / "p.csv")]),
        (toolkit, ["labels", "export", f, "--textgrid", str(out / "tg")]),
        (toolkit, ["export", f, "--what", "labels", "--source", "truth", "--out", labels_csv]),
        (toolkit, ["labels", "auto", f, "--quiet"]),
    ]
    return commands[:3] if quick else commands


def label_raw_commands(analysis: Path):
    """Auto labelling of (a fresh copy of) ``analysis`` with beats from a damaged raw session."""

    def commands(raw: Path, out: Path):
        from visemecap.toolkit.cli import main as toolkit

        copy = out / analysis.name
        shutil.copyfile(analysis, copy)
        return [(toolkit, ["labels", "auto", str(copy), "--raw", str(raw), "--quiet"])]

    return commands


#: the kinds of damaged file, each with the commands that read it
FILE_KINDS = ("raw session", "analysis file", "raw session (labelling)")


def cases_of(file_kind: str, workdir: Path) -> list[Case]:
    """Every case of one kind of damaged file (see :data:`FILE_KINDS`)."""
    workdir.mkdir(parents=True, exist_ok=True)
    if file_kind == "raw session":
        cam = write_camera_session(workdir / "cameras.h5")
        return run_cases(file_kind, cam, workdir / "raw", raw_commands)
    raw, analysis = write_simulated_pair(workdir / "sim")
    if file_kind == "analysis file":
        return run_cases(file_kind, analysis, workdir / "analysis", analysis_commands)
    return run_cases(file_kind, raw, workdir / "label", label_raw_commands(analysis))


def all_cases(workdir: Path) -> list[Case]:
    """Every case: the camera session, the analysis file, the simulated raw session under
    auto labelling."""
    return [c for k, kind in enumerate(FILE_KINDS) for c in cases_of(kind, workdir / str(k))]
