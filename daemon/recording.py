"""Rerun recordings: per-tick state buffered into columns and sent in batches.

docs/DESIGN.md: a per-tick `rr.log` of a few scalars costs 250-320 us, too much at 1 kHz, while one
`send_columns` call costs about 250 us whatever its size. So rows are appended to plain Python
lists (well under a microsecond each) and `flush()` sends each entity's column in one call.
The robot is drawn as line strips in the x-z plane (y = 0): foot, shank, thigh, upper body.

Entities: robot/links (LineStrips3D), robot/com (Points3D), state/<name> (Scalars) for every
scalar field of a row, events/<name> (TextLog) for sparse events. Timeline "time" (duration, seconds).
"""

from __future__ import annotations

from typing import Iterable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

LINK_COLORS = [(64, 64, 64), (51, 115, 204), (217, 115, 38), (77, 179, 89)]


def blueprint(scalar_groups: dict[str, Iterable[str]]) -> rrb.Blueprint:
    """The layout a person wants: the robot on the left, time series grouped on the right."""
    plots = [rrb.TimeSeriesView(name=title, origin="state", contents=[f"state/{n}" for n in names])
             for title, names in scalar_groups.items()]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="robot", origin="robot"),
            rrb.Vertical(*plots),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )


class Recorder:
    """Buffers rows and sends them as columns, one `send_columns` per entity per `flush()`.
    The sinks (file, viewer) are the caller's: `rec.set_sinks(...)`."""

    def __init__(self, names: Iterable[str], application_id: str = "standup") -> None:
        self.rec = rr.RecordingStream(application_id)
        self.names = list(names)
        self._t: list[float] = []
        self._cols: dict[str, list[float]] = {n: [] for n in self.names}
        self._strips: list[np.ndarray] = []
        self._com: list[tuple[float, float, float]] = []
        self.rows = 0

    def add(self, t: float, scalars: dict[str, float], links: list[tuple[float, float]] | None = None,
            com: tuple[float, float] | None = None) -> None:
        """One row at time t (s). `links`: the chain heel, toe, ankle... as (x, z) pairs."""
        self._t.append(t)
        for n in self.names:
            self._cols[n].append(scalars.get(n, float("nan")))
        if links is not None:
            self._strips.append(np.array([(x, 0.0, z) for x, z in links], dtype=np.float32))
        if com is not None:
            self._com.append((com[0], 0.0, com[1]))
        self.rows += 1

    def event(self, t: float, name: str, text: str) -> None:
        """A sparse event (trial start, sub-goal reached, fall) as a text log line."""
        self.rec.set_time("time", duration=t)
        self.rec.log(f"events/{name}", rr.TextLog(text))

    def flush(self) -> None:
        if not self._t:
            return
        idx = [rr.TimeColumn("time", duration=np.asarray(self._t))]
        for n, col in self._cols.items():
            self.rec.send_columns(f"state/{n}", indexes=idx, columns=rr.Scalars.columns(scalars=np.asarray(col)))
        if self._strips and len(self._strips) == len(self._t):
            strips = np.stack(self._strips)                    # rows x points x 3
            # One row: a strip per link segment, coloured per link.
            segs = [strips[:, i:i + 2, :] for i in range(strips.shape[1] - 1)]
            per_row = np.stack(segs, axis=1).reshape(-1, 2, 3)  # rows*segments x 2 x 3
            nseg = len(segs)
            colors = np.tile(np.array(LINK_COLORS[:nseg] + [LINK_COLORS[-1]] * max(0, nseg - 4), dtype=np.uint8),
                             (len(self._t), 1))
            self.rec.send_columns(
                "robot/links", indexes=idx,
                columns=rr.LineStrips3D.columns(strips=list(per_row), colors=colors).partition([nseg] * len(self._t)))
        if self._com and len(self._com) == len(self._t):
            self.rec.send_columns("robot/com", indexes=idx,
                                  columns=rr.Points3D.columns(positions=np.asarray(self._com)))
        self._t.clear()
        for col in self._cols.values():
            col.clear()
        self._strips.clear()
        self._com.clear()

    def close(self, timeout: float = 2.0) -> None:
        """Send what is buffered and wait up to `timeout` s for the sinks to take it (a viewer
        that is not listening must not hold the recording's end hostage)."""
        self.flush()
        self.rec.flush(timeout_sec=timeout)
        self.rec.disconnect()
