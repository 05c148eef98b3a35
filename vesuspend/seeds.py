"""Seed lists on the command line of the benchmarks: every random choice takes a seed."""
from __future__ import annotations


def seed_list(text: str) -> list[int]:
    """'1-8', '4' or '4-8,2,3' -> the seeds, in that order (an argparse ``type``)."""
    seeds = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi or lo) + 1))
    return seeds
