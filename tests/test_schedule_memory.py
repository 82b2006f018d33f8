"""Per-worker state stays small: schedules however far a worker grows them (a shard late in
a 1,000,000-image run grows every schedule to its index), a few bytes per position, ranks
that still mean "how often this item came before"; background lists a few bytes per file."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

from robcompose.compose.assets import BackgroundFiles, list_backgrounds
from robcompose.compose.schedules import CountSchedule, Schedule


def test_rank_counts_earlier_occurrences() -> None:
    for weights in ([0.9, 0.1], [1.0, 2.0, 3.0], [1.0] * 300):
        s = Schedule(weights, 4, "t")
        items = [s.item(j) for j in range(2000)]
        seen: dict[int, int] = {}
        for j, k in enumerate(items):
            assert s.rank(j) == seen.get(k, 0)
            seen[k] = seen.get(k, 0) + 1


def test_bytes_per_position_stay_small() -> None:
    n = 40_000
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        s = Schedule([1.0, 1.0, 1.0], 4, "mem")
        c = CountSchedule(1, 4, 4, "count")
        s.rank(n - 1)
        c.offset(n - 1)
        used = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    # items 1 byte, block snapshots 3 x 8 bytes per 32 positions, offsets 8 bytes, plus the
    # count schedule's own items: about 12 bytes per position (lists of ints: 150).
    assert used / n < 16, used / n


def test_background_list_is_compact_and_sorted(tmp_path: Path) -> None:
    names = ["b.png", "a.jpg", "Z.PNG", "ü-photo.jpg", "c.txt", ".hidden.png", "d.jpeg"]
    for name in names:
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "sub.png").mkdir()  # a folder named like an image is not a file
    files = list_backgrounds(str(tmp_path))
    expected = sorted(n for n in names if n not in ("c.txt", ".hidden.png"))
    assert [f.name for f in files] == expected
    assert files[-1] == tmp_path / expected[-1]
    for i, name in enumerate(expected):
        assert files.index_of(name) == i
    assert files.index_of("missing.png") is None
    assert files.index_of("0.png") is None


def test_background_list_bytes_per_file(tmp_path: Path) -> None:
    names = [f"frame_{i:07d}.jpg" for i in range(50_000)]  # 17 characters each
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        files = BackgroundFiles(tmp_path, names)
        used = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert len(files) == len(names)
    assert used / len(names) < 17 + 8 + 4, used / len(names)  # a Path each: 300+ bytes
