"""Read a recording back (tests, ``pixviz record`` statistics): which entities it holds, how many instances
each component has at each step of a timeline."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class RecordingContents:
    """``rows[entity][component]`` is a list of ``(time or None for static, value list)``."""

    application_id: str = ""
    blueprints: int = 0
    rows: dict[str, dict[str, list]] = field(default_factory=dict)

    @property
    def entities(self) -> set[str]:
        return set(self.rows)

    def at(self, entity: str, component: str, step: int | None) -> list | None:
        """The value of ``component`` on ``entity`` logged exactly at ``step`` (None: static)."""
        for t, v in self.rows.get(entity, {}).get(component, []):
            if t == step:
                return v
        return None

    def count(self, entity: str, component: str, step: int | None) -> int | None:
        v = self.at(entity, component, step)
        return None if v is None else len(v)

    def steps(self, entity: str, component: str) -> list:
        return sorted(t for t, _ in self.rows.get(entity, {}).get(component, []) if t is not None)


def read_recording(path: str | Path, *, timeline: str = "query", with_values: bool = True) -> RecordingContents:
    """Every chunk of the first recording in ``path``, indexed by entity, component and ``timeline`` step."""
    from rerun.chunk import RrdReader  # lazy: rerun.chunk costs 719 ms at import (measured)

    reader = RrdReader(str(path))
    recs = reader.recordings()
    out = RecordingContents(application_id=recs[0].application_id if recs else "", blueprints=len(reader.blueprints()))
    if not recs:
        return out
    for chunk in reader.store().stream():
        batch = chunk.to_record_batch()
        entity = chunk.entity_path
        names = batch.schema.names
        times = batch.column(timeline).to_pylist() if timeline in names else [None] * batch.num_rows
        if not chunk.is_static and timeline not in names:
            continue
        for name in names:
            if name in (timeline, "log_time", "rerun.controls.RowId") or name in chunk.timeline_names:
                continue
            col = batch.column(name)
            values = col.to_pylist() if with_values else [[None] * (len(v) if v is not None else 0)
                                                           for v in col.to_pylist()]
            comp = out.rows.setdefault(entity, {}).setdefault(name, [])
            for t, v in zip(times, values):
                if v is not None:
                    comp.append((t, v))
    return out
