"""Rerun recordings: the robot as its URDF moved tick by tick, per-tick state sent in column
batches, trials and events as they happen.

docs/DESIGN.md: a per-tick `rr.log` of a few scalars costs 250-320 us, too much at 1 kHz, while
one `send_columns` call costs about 250 us whatever its size. So a batch of rows arrives as
columns (`send`) and each entity's column goes out in one call.

The robot is the robot model's URDF as Rerun's own URDF loader reads it (`log_file_from_path`,
once, static, under robot/), with view coordinates saying z is up. Each recorded tick moves it
by three transforms, in the loader's named frames: the root link's placement from the pitch
(about +y, the foot centre at the origin as in drivers.kinematics) and one per revolute joint
from its angle (`rerun.urdf`'s transform from the joint's origin and axis in the URDF). The
viewer composes the chain, so there is no kinematics here; the centre of mass (robot/com) and
theta_m come from drivers.kinematics in the writer.

Entities: the loader's (rerun-sdk 0.41: robot/<robot name> in the root link's frame, each
link's visuals at robot/<robot name>/visual_geometries/<link>/visual_<n> in the link's frame, the
joints at zero on /tf_static), robot/joints/<root link> and robot/joints/<joint> (Transform3D),
robot/com (Points3D), state/<name> (Scalars) for every scalar field of a row, events/<name> (TextLog)
for sparse events, trials/... for each trial's result (`trial`). Timelines on every row: "time"
(duration, s: t = k dt) and "tick" (sequence: the daemon's tick counter k), to step through ticks
one by one.
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.urdf import UrdfTree

ROBOT = "robot"          # the URDF's entity prefix and the 3D view's origin
# The frame the root link's per-tick placement is given in: the robot/ entity's own (implicit)
# frame, which the 3D view shows and the view coordinates are logged on.
ROBOT_FRAME = f"tf#/{ROBOT}"
# The revolute joints the loader's model must have: each is moved by the row field of its name.
JOINTS = ("knee", "hip")


# The 3D view's camera: from the robot's right side (-y) and a little above, 1.3 m off, at the
# middle of the space it moves in (0.7 m long, lying towards +x or standing up to 0.7 m), so that
# the x-z plane it moves in faces the viewer with x to the right and z up.
SIDE_VIEW = rrb.EyeControls3D(position=(0.2, -1.3, 0.5), look_target=(0.2, 0.0, 0.3), eye_up=(0.0, 0.0, 1.0))


def blueprint(scalar_groups: dict[str, Iterable[str]]) -> rrb.Blueprint:
    """The layout a person wants: the robot and the trials' log on the left, time series
    grouped on the right."""
    plots = [rrb.TimeSeriesView(name=title, origin="state", contents=[f"state/{n}" for n in names])
             for title, names in scalar_groups.items()]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(name="robot", origin=ROBOT, eye_controls=SIDE_VIEW),
                         rrb.TextLogView(name="trials", origin="trials"),
                         row_shares=[4, 1]),
            rrb.Vertical(*plots),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )


class UrdfPose:
    """The per-tick transforms of the URDF's links, from the robot's pitch and joint angles (rad).
    Read from the URDF once: the root link, the revolute joints (which must be `JOINTS`) and the
    foot centre in the root link's frame (midway between its toe and heel frames)."""

    def __init__(self, urdf: str) -> None:
        self.tree = UrdfTree.from_file_path(urdf, entity_path_prefix=ROBOT)
        self.root = self.tree.root_link().name
        moving = {j.name: j for j in self.tree.joints() if j.joint_type != "fixed"}
        if sorted(moving) != sorted(JOINTS) or any(moving[n].joint_type != "revolute" for n in JOINTS):
            raise ValueError(f"{urdf}: expected the revolute joints {', '.join(JOINTS)}, "
                             f"got {', '.join(f'{n} ({j.joint_type})' for n, j in moving.items())}")
        self.joints = [moving[n] for n in JOINTS]
        foot = [j for j in self.tree.joints() if j.child_link in ("toe", "heel")]
        if len(foot) != 2 or any(j.parent_link != self.root for j in foot):
            raise ValueError(f"{urdf}: toe and heel must be fixed frames of the root link {self.root}")
        self.foot = np.mean([j.origin_xyz for j in foot], axis=0)

    def base(self, pitch: np.ndarray) -> rr.ComponentColumnList:
        """The root link's placement in ROBOT_FRAME for each pitch (rad, about +y): rotated by
        the pitch about its origin, then moved so that the foot centre is at the origin."""
        c, s = np.cos(pitch), np.sin(pitch)
        fx, fy, fz = self.foot
        # R_y(pitch) applied to the foot centre, negated
        translation = np.column_stack((-(c * fx + s * fz), np.full_like(pitch, -fy), -(-s * fx + c * fz)))
        zero = np.zeros_like(pitch)
        quaternion = np.column_stack((zero, np.sin(0.5 * pitch), zero, np.cos(0.5 * pitch)))      # xyzw
        n = len(pitch)
        return rr.Transform3D.columns(translation=translation, quaternion=quaternion,
                                      parent_frame=[ROBOT_FRAME] * n, child_frame=[self.root] * n)


class Recorder:
    """Sends batches of rows as columns, one `send_columns` per entity per `send`. The sinks
    (file, viewer) are the caller's: `rec.set_sinks(...)`, then `robot()` once."""

    def __init__(self, urdf: str, application_id: str = "standup") -> None:
        self.rec = rr.RecordingStream(application_id)
        self.urdf = urdf
        self.pose = UrdfPose(urdf)
        self.rows = 0

    def robot(self) -> None:
        """The URDF through Rerun's loader and the view coordinates (x forward, z up), static:
        logged once, for every time and tick."""
        self.rec.log(ROBOT, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log_file_from_path(self.urdf, entity_path_prefix=ROBOT, static=True)

    def send(self, t: np.ndarray, k: np.ndarray, scalars: dict[str, np.ndarray], pitch: np.ndarray,
             com: np.ndarray | None = None) -> None:
        """One batch of rows: times t (s), ticks k, a column per scalar entity (its values, one a
        row; the joints' angles in rad among them), the pitch (rad) and the centre of mass (x, z)
        from the foot centre (m, rows x 2)."""
        if not len(t):
            return
        send = self.rec.send_columns
        idx = [rr.TimeColumn("time", duration=t), rr.TimeColumn("tick", sequence=k)]
        for n, col in scalars.items():
            send(f"state/{n}", indexes=idx, columns=rr.Scalars.columns(scalars=col))
        p = self.pose
        send(f"{ROBOT}/joints/{p.root}", indexes=idx, columns=p.base(pitch))
        for j in p.joints:
            send(f"{ROBOT}/joints/{j.name}", indexes=idx,
                 columns=j.compute_transform_columns(scalars[j.name], clamp=False))
        if com is not None:
            send(f"{ROBOT}/com", indexes=idx,
                 columns=rr.Points3D.columns(positions=np.column_stack((com[:, 0], np.zeros(len(t)), com[:, 1]))))
        self.rows += len(t)

    def scalars(self, name: str, t: list[float], k: list[int], values: list[float]) -> None:
        """A scalar entity of its own rows (a controller's field, on the ticks it gave one)."""
        self.rec.send_columns(f"state/{name}",
                              indexes=[rr.TimeColumn("time", duration=np.asarray(t)),
                                       rr.TimeColumn("tick", sequence=np.asarray(k, dtype=np.int64))],
                              columns=rr.Scalars.columns(scalars=np.asarray(values)))

    def _at(self, t: float, k: int) -> None:
        self.rec.set_time("time", duration=t)
        self.rec.set_time("tick", sequence=k)

    def event(self, t: float, k: int, name: str, text: str) -> None:
        """A sparse event (a state transition) as a text log line at time t (s), tick k."""
        self._at(t, k)
        self.rec.log(f"events/{name}", rr.TextLog(text))

    def trial(self, t: float, k: int, row: dict[str, Any]) -> None:
        """A session's trial result (a SessionRunner listener's row) at the tick it was
        published, t (s), k: trials/index (the trial's number), trials/outcome (a text line:
        outcome, sub-goals achieved of chosen, duration, why it ended, the session guard's
        decision), trials/subgoals (text: the sub-goal postures in the order chosen, deg) and,
        for plots over a session, trials/chosen and trials/achieved (counts). A row without a trial number (a session
        ended between trials) is a line on events/session."""
        self._at(t, k)
        log = self.rec.log
        if "trial" not in row:
            log("events/session", rr.TextLog(f"{row.get('session', 'session')}: {row.get('outcome')}"
                                              f" ({row.get('reason', '')}), {row.get('trials', 0)} trials"))
            return
        outcome = str(row.get("outcome"))
        chosen = row.get("subgoals")
        achieved = row.get("achieved", row.get("subgoal_index"))
        text = f"trial {row['trial']}: {outcome}"
        if chosen is not None:
            text += f", {achieved} of {chosen} sub-goals"
        if row.get("duration") is not None:
            text += f", {row['duration']:.2f} s"
        if row.get("reason"):
            text += f" ({row['reason']})"
        if isinstance(row.get("guard"), dict):           # the session guard's decision after it
            text += f"; guard: {row['guard'].get('event')}"
        ok = outcome in ("stood", "completed")
        log("trials/index", rr.Scalars(float(row["trial"])))
        log("trials/outcome", rr.TextLog(text, level=rr.TextLogLevel.INFO if ok else rr.TextLogLevel.WARN))
        if row.get("path") is not None:
            log("trials/subgoals", rr.TextLog(" > ".join(
                "(" + ", ".join(f"{v:g}" for v in p) + ")" for p in row["path"])))
        if chosen is not None:
            log("trials/chosen", rr.Scalars(float(chosen)))
        if achieved is not None:
            log("trials/achieved", rr.Scalars(float(achieved)))

    def close(self, timeout: float = 2.0) -> None:
        """Wait up to `timeout` s for the sinks to take what was sent (a viewer that is not
        listening must not hold the recording's end hostage)."""
        self.rec.flush(timeout_sec=timeout)
        self.rec.disconnect()
