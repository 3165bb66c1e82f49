"""Converting a version-1 result store to the current schema, in place (``safeneg-bench migrate``).

Version 1 stored normalized metrics and a copy of each BC-Pref reference under every split that
shared it. The conversion keeps every recorded number that is raw (episodes, config, dataset,
provenance, wall times) and drops the normalized ones; each reference keeps one file, at its
``pref<|D_P|>`` path, and its copies are removed. Checkpoints move with their results. Nothing is
retrained, so a leaderboard made from the converted store has the same numbers.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from safeneg_bench.runs.results import SCHEMA_VERSION, Result, ResultError, find_results, read_json, write_result


def migrate_store(out: Path) -> tuple[int, int]:
    """Convert every version-1 result under ``out``; returns (converted, shared copies removed).
    Every file is read and converted before any is written, so a store with one bad file is left
    as it was."""
    plans = []
    for path in find_results(out):
        record = read_json(path)
        if record.get("schema_version") != 1:
            continue
        try:
            result = migrate_v1(record)
        except (ResultError, ValueError) as err:
            raise ResultError(f"{path}: cannot convert ({err})") from None
        target = None if result is None else result.identity(result.dataset.key).path(out)
        plans.append((path, result, target))
    targets = [t for _, _, t in plans if t is not None]
    if len(set(targets)) != len(targets):
        raise ResultError(f"{out}: two version-1 results convert to the same path; nothing was changed")
    for path, result, target in plans:
        if result is not None:
            write_result(target, result)
            checkpoint = path.with_suffix(".pt")
            if checkpoint.exists():
                checkpoint.replace(target.with_suffix(".pt"))
        if target != path:
            path.unlink()
    for folder in sorted({p.parent for p, _, _ in plans}, key=lambda p: len(p.parts), reverse=True):
        while folder != out and folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
            folder = folder.parent
    return len(targets), len(plans) - len(targets)


def migrate_v1(record: dict) -> Result | None:
    """A version-1 record as a version-2 result, or None for a shared BC-Pref copy (its owner,
    the same model and episodes, is migrated). Normalized metrics and the reference summary are
    dropped: they are recomputed from the episodes when read."""
    if record.get("schema_version") != 1:
        raise ValueError(f"schema_version {record.get('schema_version')!r}, expected 1")
    if "shared_from" in record:
        return None
    kept = {f.name for f in fields(Result)}
    values = {k: v for k, v in record.items() if k in kept}
    values.update(schema_version=SCHEMA_VERSION)
    values.setdefault("dataset", None)
    return Result.from_json(values, where="migrated record")
