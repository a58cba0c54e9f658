"""The default VPR layout of an import: validation and test splits where the source has none,
and queries and database within each split.

Applied by `assign` when no ``--split`` rule is given (``--split`` rules replace it: the user's
layout is theirs). The splits the format leaves out of {val, test} are carved from
the ``train`` frames (an import holds one scene):

- **whole sessions** where the training frames hold at least `MIN_SESSIONS` sessions
  (Cambridge's seqN folders): the last sessions in natural name order (seq10 after seq9), until the split holds at least
  `VAL_SHARE` (val) / `TEST_SHARE` (test) of the training frames; at least one session
  stays in train;
- else **contiguous blocks of the trajectory** in name order (captures are named in the order
  they were shot): train the first frames, then a val block of `VAL_SHARE`, then a test block
  of `TEST_SHARE` of the frames (at least `MIN_BLOCK` frames each), so that validation and test
  places are not the neighbours of training frames.

Roles (`default_roles`, when no ``--role`` rule picks a frame): in a split with two or more
sessions the database is its largest session and the queries are the others (places seen
again at another time); in a split with one session, every 2nd frame in name order is a query.

After writing, `layout_warnings` flags val and test when they have fewer than `MIN_QUERIES`
queries with a positive (one query then moves Recall@1 by more than 5 points), or none.
"""
from __future__ import annotations

import re
from collections import Counter
from dataclasses import replace

from ugna.data.importers.common import SourceFrame

VAL_SHARE = 0.15
"""Share of a scene's training frames carved into val (when the source gives no val)."""
TEST_SHARE = 0.15
"""Share of a scene's training frames carved into test (when the source gives no test)."""
MIN_SESSIONS = 3
"""Sessions a scene's training frames need for val / test to be carved as whole sessions."""
MIN_BLOCK = 4
"""Fewest frames of a carved val or test block (two queries and two database frames)."""
MIN_QUERIES = 20
"""Below this many queries with a positive, a split's Recall@1 moves > 5 points per query."""


def carve_splits(frames: list[SourceFrame]) -> tuple[list[SourceFrame], list[str]]:
    """`frames` with the val / test splits the format gave none of carved from train (module
    docstring), and a note saying what was carved and how."""
    missing = [s for s in ("val", "test") if not any(f.split == s for f in frames)]
    if not missing:
        return frames, []
    train = sorted((f for f in frames if f.split == "train"), key=lambda f: f.name)
    sessions = sorted({f.session for f in train}, key=natural_key)
    if len(sessions) >= MIN_SESSIONS:
        split_of, how = _carve_sessions(train, sessions, missing), "whole sessions"
    else:
        split_of, how = _carve_blocks(train, missing), "contiguous blocks in name order"
    notes = []
    if split_of:
        counts = Counter(split_of.values())
        notes.append(", ".join(f"{s} {counts[s]} frames" for s in missing if counts[s])
                     + f" carved from the {len(train)} training frames ({how}; give --split "
                     "rules to choose them yourself)")
    return [replace(f, split=split_of.get(f.name, f.split)) for f in frames], notes


def natural_key(name: str) -> list:
    """Sort key that orders numbers by value: seq2 before seq10."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def _carve_sessions(train: list[SourceFrame], sessions: list[str],
                    missing: list[str]) -> dict[str, str]:
    size = Counter(f.session for f in train)
    left = list(sessions)
    out: dict[str, str] = {}
    for split in missing:
        share = VAL_SHARE if split == "val" else TEST_SHARE
        taken = 0
        while left[1:] and taken < share * len(train):
            session = left.pop()
            taken += size[session]
            out.update({f.name: split for f in train if f.session == session})
    return out


def _carve_blocks(train: list[SourceFrame], missing: list[str]) -> dict[str, str]:
    n = len(train)
    sizes = {s: max(MIN_BLOCK, round((VAL_SHARE if s == "val" else TEST_SHARE) * n))
             for s in missing}
    if n - sum(sizes.values()) < MIN_BLOCK:  # too few frames to carve: leave it to the check
        return {}
    out, end = {}, n
    for split in reversed(missing):  # test last in the trajectory, val before it
        for f in train[end - sizes[split]:end]:
            out[f.name] = split
        end -= sizes[split]
    return out


def default_roles(frames: list[SourceFrame]) -> dict[str, str]:
    """The default role rule (module docstring): per split, the largest session the database
    and the other sessions queries; a split of one session alternates in name order."""
    roles: dict[str, str] = {}
    for split in sorted({f.split for f in frames}):
        part = sorted((f for f in frames if f.split == split), key=lambda f: f.name)
        size = Counter(f.session for f in part)
        if len(size) >= 2:
            database = max(sorted(size), key=lambda s: size[s])
            roles.update({f.name: "database" if f.session == database else "query" for f in part})
        else:
            roles.update({f.name: "query" if i % 2 == 1 else "database"
                          for i, f in enumerate(part)})
    return roles


def layout_warnings(positives_per_split: dict[str, dict]) -> list[str]:
    """One warning per evaluation split (val, test) with fewer than `MIN_QUERIES` queries that
    have a positive (`positives_per_split`: `ugna.data.info.dataset_summary`'s ``positives``)."""
    out = []
    for split in ("val", "test"):
        p = positives_per_split.get(split)
        scored = 0 if p is None else p["queries"] - p["without_positive"]
        if scored == 0:
            out.append(f"split {split!r} has no query with a positive: its recall cannot be "
                       "measured (a larger --pos-dist, or --split rules that give it places "
                       "seen twice)")
        elif scored < MIN_QUERIES:
            out.append(f"split {split!r} has {scored} queries with a positive (fewer than "
                       f"{MIN_QUERIES}): its Recall@1 moves {100 / scored:.1f} points per query")
    return out
