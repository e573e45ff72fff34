"""``rig repair FILE --out REPAIRED``: a readable copy of a session whose writer failed.

A rig whose disk filled (or hit a file-size limit or an I/O error) while recording stops and
exits 1; HDF5 may then refuse the file as "truncated". This command writes a repaired copy
(the original is never touched) and lists the takes it holds. Exit 3 when the file is not
repairable this way, ``--out`` exists or is the file itself. Takes whose bytes do not match
their checksums are withdrawn in the copy (marked aborted, with the reason) and listed.
"""

from __future__ import annotations

from visemecap.rig.session_file import repair_session


def register(sub) -> None:
    p = sub.add_parser(
        "repair",
        description="Write a readable copy of a raw session file that a rig left unreadable "
        "when writing failed (disk full, file-size limit, I/O error; `rig inspect` then says "
        "'truncated'). The copy is extended to the end of file HDF5 recorded; every take "
        "ended before the failure is in it, the take cut off reads as incomplete. The "
        "original is never modified. Takes are checked against their checksums: verified and "
        "unverified-but-readable takes are kept, damaged ones are withdrawn (marked aborted in "
        "the copy) and listed. Exits 3 if --out exists or the damage is of another kind.",
    )
    p.add_argument("file", help="the damaged raw session (.h5); read only")
    p.add_argument("--out", required=True, help="the repaired copy to write (must not exist)")
    p.set_defaults(func=run)


def run(args) -> int:
    r = repair_session(args.file, args.out)
    grown = (
        f"{r.original_bytes} bytes extended to the stored end of file {r.stored_eof}"
        if r.stored_eof > r.original_bytes
        else f"{r.original_bytes} bytes copied"
    )
    print(
        f"repaired copy {args.out}: {grown}; {len(r.complete_takes)} complete take(s), "
        f"{len(r.incomplete_takes)} incomplete: {', '.join(r.incomplete_takes) or 'none'}"
    )
    print(
        f"checksums: {len(r.verified_takes)} take(s) verified, kept; "
        f"{len(r.unverified_takes)} unverified but readable, kept: "
        f"{', '.join(r.unverified_takes) or 'none'}; {len(r.damaged_takes)} damaged, withdrawn "
        f"(end row marked aborted in the copy): {', '.join(r.damaged_takes) or 'none'}"
    )
    return 0
