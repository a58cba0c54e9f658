"""Assignment rules: which split, session and role each imported frame gets.

A rule is ``VALUE=SELECTOR``; selectors pick frames by name:

==================  ====================================================================
``every:N[:K]``     frames whose index in name order is K modulo N (K defaults to 0)
``glob:PATTERN``    `fnmatch` on the name (``*`` also matches ``/``), e.g. ``seq3/*``
``regex:PATTERN``   `re.search` on the name
``list:FILE``       names listed in FILE (a path as given, relative to the working directory),
                    one per line (blank lines and ``#`` comments skipped); a name may omit its
                    extension. Every listed name must match a frame.
==================  ====================================================================

Order: the format's default split and session, then ``--split`` and ``--session`` rules in
order (later ones override earlier), then - without ``--split`` rules - the default VPR layout
(`ugna.data.importers.layout`: val / test carved from train where the format has none), then
the default role rule (`ugna.data.importers.layout.default_roles`), then ``--role`` rules in
order. A rule that selects no frame is an error (a typo, most likely).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, replace
from fnmatch import fnmatchcase
from pathlib import Path, PurePosixPath

from ugna.data.frame import ROLES, SPLITS
from ugna.data.importers.common import ImportOptions, SourceFrame
from ugna.data.importers.layout import carve_splits, default_roles
from ugna.errors import DataError, UgnaError

SELECTORS = ("every", "glob", "regex", "list")


@dataclass(frozen=True)
class Rule:
    """One parsed ``--ATTRIBUTE VALUE=KIND:ARG`` rule."""

    attribute: str  # split | session | role
    value: str
    kind: str  # one of SELECTORS
    arg: str
    text: str  # as written, for messages

    def __str__(self) -> str:
        return f"--{self.attribute} {self.text}"


def parse_rule(attribute: str, text: str) -> Rule:
    """``'test=every:8'`` -> `Rule`; bad syntax or values raise `UgnaError` saying what to write."""
    value, eq, selector = text.partition("=")
    kind, colon, arg = selector.partition(":")
    flag = f"--{attribute} {text}"
    if not (eq and colon and value and arg) or kind not in SELECTORS:
        raise UgnaError(f"{flag}: expected VALUE=SELECTOR with SELECTOR one of every:N[:K], "
                        "glob:PATTERN, regex:PATTERN, list:FILE")
    allowed = {"split": SPLITS, "role": ROLES}.get(attribute)
    if allowed is not None and value not in allowed:
        raise UgnaError(f"{flag}: {attribute} must be one of {', '.join(allowed)}, got {value!r}")
    rule = Rule(attribute, value, kind, arg, text)
    _check_arg(rule)
    return rule


def _check_arg(rule: Rule) -> None:
    if rule.kind == "every":
        _every_args(rule)
    elif rule.kind == "regex":
        try:
            re.compile(rule.arg)
        except re.error as e:
            raise UgnaError(f"{rule}: bad regular expression ({e})") from None


def _every_args(rule: Rule) -> tuple[int, int]:
    parts = rule.arg.split(":")
    try:
        n, k = int(parts[0]), int(parts[1]) if len(parts) == 2 else 0
    except ValueError:
        n, k = 0, 0
    if len(parts) > 2 or n < 1 or not 0 <= k < n:
        raise UgnaError(f"{rule}: expected every:N or every:N:K with N >= 1 and 0 <= K < N")
    return n, k


def select(rule: Rule, names: list[str]) -> set[str]:
    """The names (from `names`, sorted) that the rule's selector picks."""
    if rule.kind == "every":
        n, k = _every_args(rule)
        return {name for i, name in enumerate(names) if i % n == k}
    if rule.kind == "glob":
        return {name for name in names if fnmatchcase(name, rule.arg)}
    if rule.kind == "regex":
        pattern = re.compile(rule.arg)
        return {name for name in names if pattern.search(name)}
    return _select_list(rule, names)


def _select_list(rule: Rule, names: list[str]) -> set[str]:
    path = Path(rule.arg)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise DataError(path, f"cannot read the list file of {rule} ({e.strerror or e})") from None
    known, by_stem = set(names), {}
    for name in names:
        by_stem.setdefault(str(PurePosixPath(name).with_suffix("")), []).append(name)
    picked: set[str] = set()
    for lineno, line in enumerate(lines, 1):
        entry = line.split("#", 1)[0].strip()
        if not entry:
            continue
        hits = [entry] if entry in known else by_stem.get(entry, [])
        if not hits:
            raise DataError(path, f"{entry!r} (from {rule}) matches no frame", lineno)
        picked.update(hits)
    return picked


def parse_rules(options: ImportOptions) -> dict[str, list[Rule]]:
    """All of the options' rules, parsed (syntax errors surface before any work is done)."""
    return {a: [parse_rule(a, text) for text in getattr(options, a)]
            for a in ("split", "session", "role")}


def assign(frames: list[SourceFrame], options: ImportOptions) -> tuple[list[SourceFrame], list[str]]:
    """(frames with split, session and role set by the defaults and the options' rules, notes
    on what the default layout carved). Without ``--split`` rules the splits the format gives
    none of are carved from train (`ugna.data.importers.layout`)."""
    rules = parse_rules(options)
    names = sorted(f.name for f in frames)
    values = {a: {f.name: getattr(f, a) for f in frames} for a in ("split", "session")}
    for attribute in ("split", "session"):
        _apply(rules[attribute], names, values[attribute])
    out = [replace(f, split=values["split"][f.name], session=values["session"][f.name])
           for f in frames]
    notes: list[str] = []
    if not rules["split"]:
        out, notes = carve_splits(out)
    roles = default_roles(out)
    roles.update({f.name: f.role for f in out if f.role is not None})
    _apply(rules["role"], names, roles)
    return [replace(f, role=roles[f.name]) for f in out], notes


def _apply(rules: list[Rule], names: list[str], values: dict[str, str]) -> None:
    for rule in rules:
        picked = select(rule, names)
        if not picked:
            raise UgnaError(f"{rule} selects no frame (names look like {names[0]!r})")
        for name in picked:
            values[name] = rule.value
