"""Schedules stay small however far a worker grows them (a shard late in a 1,000,000-image
run grows every schedule to its index): a few bytes per position, ranks that still mean
"how often this item came before"."""

from __future__ import annotations

import tracemalloc

from robcompose.compose.plan import CountSchedule, Schedule


def test_rank_counts_earlier_occurrences() -> None:
    for weights in ([0.9, 0.1], [1.0, 2.0, 3.0], [1.0] * 300):
        s = Schedule(weights, 4, "t")
        items = [s.item(j) for j in range(2000)]
        seen: dict[int, int] = {}
        for j, k in enumerate(items):
            assert s.rank(j) == seen.get(k, 0)
            seen[k] = seen.get(k, 0) + 1


def test_bytes_per_position_stay_small() -> None:
    n = 200_000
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
    # count schedule's own items: about 11 bytes per position (a list of ints: 80+).
    assert used / n < 16, used / n
