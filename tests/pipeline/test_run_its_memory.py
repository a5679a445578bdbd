"""A run that Ray's memory monitor ends is reported in two lines with the resume
command; the restart of a learner killed for memory is in the coordinator."""

from __future__ import annotations

import pytest
from ray.exceptions import OutOfMemoryError

from pipeline.run_its import _out_of_memory


def test_an_out_of_memory_end_names_the_run_the_store_and_the_resume_command(
    capsys: pytest.CaptureFixture[str],
) -> None:
    exc = OutOfMemoryError(
        "2 worker(s) were killed due to the node running low on memory.\n"
        "Memory on the node was 22.37GB used / 23.54GB limit\nTop 10 memory users: ..."
    )
    assert _out_of_memory("u4-n80-lower", "/data/store", exc) == 1
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.splitlines()
    assert lines == [
        "run_its.py: error: run u4-n80-lower stopped, out of memory: "
        "2 worker(s) were killed due to the node running low on memory.",
        "every finished step is kept in /data/store; lower the batch sizes or free memory, "
        "then resume with: python pipeline/run_its.py --resume u4-n80-lower",
    ]
