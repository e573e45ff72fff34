"""Atomic replacement: the target is always either its old or its new whole content."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from visemecap.atomic import atomic_open, atomic_path, atomic_symlink, remove_stale_temp_files


def _temps(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_the_new_content_replaces_the_file_only_at_a_clean_end(tmp_path):
    path = tmp_path / "out.csv"
    path.write_text("old\n")
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write("new, half")
        assert path.read_text() == "old\n"  # untouched until the commit
        fh.write(" and whole\n")
    assert path.read_text() == "new, half and whole\n"
    assert _temps(tmp_path) == []


def test_an_error_leaves_the_old_file_and_no_temporary_file(tmp_path):
    path = tmp_path / "lib.json"
    path.write_text("old")
    with pytest.raises(RuntimeError, match="writer bug"):
        with atomic_open(path, "w") as fh:
            fh.write("partial")
            raise RuntimeError("writer bug")
    assert path.read_text() == "old"
    assert _temps(tmp_path) == []
    with pytest.raises(KeyboardInterrupt):  # also for an interrupt
        with atomic_path(tmp_path / "new.h5") as tmp:
            tmp.write_bytes(b"x")
            raise KeyboardInterrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib.json"]


def test_a_file_written_by_path_keeps_its_bytes_and_gets_the_umask_permissions(tmp_path):
    data = np.arange(10.0)
    path = tmp_path / "truth.npz"
    with atomic_open(path, "wb", fsync=False) as fh:
        np.savez(fh, x=data)  # a file object: np.savez adds no ".npz" of its own
    np.testing.assert_array_equal(np.load(path)["x"], data)
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    with pytest.raises(ValueError, match="mode"):
        with atomic_open(path, "a"):
            pass


def test_without_overwrite_a_file_that_appeared_meanwhile_is_kept_and_so_is_the_work(tmp_path):
    path = tmp_path / "a.h5"
    with pytest.raises(FileExistsError) as exc:
        with atomic_path(path, overwrite=False) as tmp:
            tmp.write_bytes(b"mine")
            path.write_bytes(b"theirs")  # another process created it meanwhile
    assert path.read_bytes() == b"theirs"
    kept = exc.value.filename2
    assert kept is not None and open(kept, "rb").read() == b"mine"
    with atomic_path(tmp_path / "b.h5", overwrite=False) as tmp:
        tmp.write_bytes(b"fresh")
    assert (tmp_path / "b.h5").read_bytes() == b"fresh"


def test_stale_temporary_files_of_dead_writers_are_removed_live_ones_kept(tmp_path):
    path = tmp_path / "x.analysis.h5"
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    dead_pid = int(dead.stdout)
    stale = tmp_path / f".x.analysis.h5.{dead_pid}.abcd1234.tmp"
    older_style = tmp_path / f".x.analysis.h5.{dead_pid}.tmp"
    live = tmp_path / f".x.analysis.h5.{os.getpid()}.ffff0000.tmp"
    other = tmp_path / f".y.h5.{dead_pid}.abcd1234.tmp"
    for p in (stale, older_style, live, other):
        p.write_bytes(b"")
    assert sorted(remove_stale_temp_files(path)) == sorted([stale, older_style])
    assert live.exists() and other.exists()


def test_a_process_killed_while_writing_leaves_the_old_file(tmp_path):
    path = tmp_path / "model.toml"
    path.write_text("old = 1\n")
    child = textwrap.dedent("""
        import sys
        from visemecap.atomic import atomic_open
        with atomic_open(sys.argv[1], "w") as fh:
            fh.write("new = "); fh.flush()
            print("writing", flush=True); sys.stdin.readline()
            fh.write("2\\n")
    """)
    proc = subprocess.Popen(
        [sys.executable, "-c", child, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "writing"
    proc.kill()
    proc.wait(10)
    assert path.read_text() == "old = 1\n"
    assert len(_temps(tmp_path)) == 1  # the dead writer's partial file, until cleaned up
    assert len(remove_stale_temp_files(path)) == 1 and _temps(tmp_path) == []


def test_a_symlink_is_replaced_in_one_step(tmp_path):
    link = tmp_path / "metronome"
    atomic_symlink("/dev/pts/1", link)
    atomic_symlink("/dev/pts/2", link)
    assert os.readlink(link) == "/dev/pts/2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metronome"]
