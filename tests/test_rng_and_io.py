"""Per-run random schedules and atomic file writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def test_schedule_streams_differ_for_names_sharing_a_prefix() -> None:
    from robcompose.rng import schedule_rng

    a = schedule_rng(0, "identity:sphero", 0).permutation(64)
    b = schedule_rng(0, "identity:copter", 0).permutation(64)
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(a, schedule_rng(0, "identity:sphero", 0).permutation(64))


def test_atomic_writes_get_normal_permissions(tmp_path: Path) -> None:
    import os
    import stat

    from robcompose.images import write_bytes_atomic

    target = tmp_path / "x.bin"
    write_bytes_atomic(target, b"abc")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
    assert target.read_bytes() == b"abc"
    assert [p.name for p in tmp_path.iterdir()] == ["x.bin"]
