"""Damaged HDF5 metadata (tests/faults/metadata_fuzz.py): every attribute, dataset and group of
a raw session and of an analysis file removed, retyped, reshaped, truncated or stripped of a
field, and inspect / export / label run on each: exit 0 (damage in something the command does
not need) or 3 with a one-line message, never a traceback, never a Python class name."""

import pytest

from tests.faults.metadata_fuzz import FILE_KINDS, cases_of, mutations, write_camera_session


def test_the_fuzzer_damages_every_kind_of_object(tmp_path):
    kinds = {m.kind for m in mutations(write_camera_session(tmp_path / "s.h5"))}
    assert kinds == {"delete", "retype", "reshape", "truncate", "drop-field", "as-dataset"}


@pytest.mark.parametrize("file_kind", FILE_KINDS)
def test_damaged_metadata_gives_exit_3_and_a_message(file_kind, tmp_path):
    cases = cases_of(file_kind, tmp_path)
    assert len(cases) > 50
    failed = [f"{c.mutation}: {o.describe()}" for c in cases for o in c.outcomes if not o.survived]
    assert not failed, "\n".join(failed[:20])
    # the damage is seen: most cases are refused by the command that reads everything
    refused = sum(c.outcomes[0].code == 3 for c in cases)
    assert refused > 0.5 * len(cases), f"only {refused} of {len(cases)} refused"
