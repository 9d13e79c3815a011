"""The simulated robot: physics plus sensors behind one small API.

This is what the simulated CAN nodes, the Gymnasium environment and the offline trainer drive:
`reset()` to the start pose, `step(tau_hip, tau_knee)` once per control period,
`sample_sensors()` for what the real robot's sensors would say, `truth()` for tests and task
rules. Joint order in every public call is (hip theta1, knee theta2), the thesis's order.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from standup.learning.rewards import SERVO_B, SERVO_K
from standup.sim_bus.config import RobotConfig, load_robot_config
from standup.sim_bus.physics import Physics
from standup.sim_bus.sensors import SensorModel, SensorSample


@dataclass(frozen=True)
class GroundTruth:
    """The simulator's true state at time `t` (s). Angles in rad, positions in m (world x-z)."""

    t: float
    x: float
    z: float
    pitch: float            # theta0
    hip: float              # theta1
    knee: float             # theta2
    x_rate: float
    z_rate: float
    pitch_rate: float
    hip_rate: float
    knee_rate: float
    com: tuple[float, float]
    theta_m: float          # angle from vertical of foot centre -> centre of mass (rad)
    head_height: float
    hip_height: float
    contacts: dict[str, bool]
    contact_forces: dict[str, tuple[float, float]]
    tau: tuple[float, float]  # applied hip, knee torque after saturation (N m)

    def touching(self) -> tuple[bool, bool, bool, bool]:
        """Which parts touch the ground: (foot, knee, hip, head), as the task rules take them."""
        c = self.contacts
        return (c["toe"] or c["heel"], c["knee_point"], c["hip_point"], c["head"])


@dataclass(frozen=True)
class Snapshot:
    """Everything that makes the simulated robot's next ticks what they are: the physics'
    saved state (`Physics.save`: state, time, contacts) and the sensors (filters and noise
    generator). `SimRobot.restore` on a robot of the same config and engine continues exactly
    where `snapshot` was taken."""

    physics: tuple
    sensors: Any


ENGINES = ("builtin", "mujoco")


class SimRobot:
    """The simulated robot. `seed` fixes the sensor noise; the physics is deterministic.
    `engine`: "builtin" (`sim_bus.physics`, the project's own) or "mujoco"
    (`sim_bus.mujoco_physics`, with `mujoco`'s settings); the rest is the same either way."""

    def __init__(self, cfg: RobotConfig | None = None, seed: int = 0, engine: str = "builtin",
                 mujoco: Any = None) -> None:
        self.cfg = cfg if cfg is not None else load_robot_config()
        if engine == "builtin":
            self.physics: Physics = Physics(self.cfg)
        elif engine == "mujoco":
            from standup.sim_bus.mujoco_physics import MujocoConfig, MujocoPhysics
            self.physics = MujocoPhysics(self.cfg, mujoco if mujoco is not None else MujocoConfig())
        else:
            raise ValueError(f"engine: expected one of {', '.join(ENGINES)}, got {engine!r}")
        self.engine = engine
        self.seed = seed
        self.dt = self.cfg.physics.dt
        self.sensors = SensorModel(self.cfg.sensors, self.dt, np.random.default_rng(seed))
        self._settled: tuple | None = None
        self.reset()

    # ------------------------------------------------------------------ control
    def reset(self) -> None:
        """Put the robot in the start pose: lying, joints straight, settled under gravity."""
        if self._settled is None:
            self._settled = self._settle()
        # The whole saved state, contacts included: dropping the tangential springs' preload
        # would let the "settled" robot slide a few mm at the start of every trial.
        self.physics.load(self._settled)
        self.physics.t = 0.0
        self.sensors.reset(self.physics.q[2], self.physics.v[2])

    def snapshot(self) -> Snapshot:
        return Snapshot(self.physics.save(), copy.deepcopy(self.sensors))

    def restore(self, snap: Snapshot) -> None:
        """Continue from `snap` (taken on a robot of the same config, engine and parameters)."""
        self.physics.load(snap.physics)
        self.sensors = copy.deepcopy(snap.sensors)

    def set_state(self, q: list[float], v: list[float] | None = None) -> None:
        """Place the robot: q = [x, z, pitch, hip, knee] (rad, m), v likewise (default 0)."""
        self.physics.set_state(_to_pin(q), _to_pin(v) if v is not None else None)
        self.sensors.reset(self.physics.q[2], self.physics.v[2])

    def step(self, tau_hip: float, tau_knee: float, w_hip: float = 0.0, w_knee: float = 0.0) -> None:
        """One control period (cfg.physics.dt) with the joint torques held (N m) and external
        torques w at the joints besides the motors' (N m, Physics.step)."""
        self.physics.step(tau_hip, tau_knee, w_hip, w_knee)

    def set_params(self, **changes: object) -> None:
        """Change physical parameters at run time (see Physics.set_params); the start pose is
        settled again under the new parameters at the next reset()."""
        self.physics.set_params(**changes)
        self._settled = None

    # ------------------------------------------------------------------ reading
    def sample_sensors(self) -> SensorSample:
        """What the encoders and inclinometer report at this tick."""
        q, v = self.physics.q, self.physics.v
        return self.sensors.sample(hip=q[4], knee=q[3], pitch=q[2], pitch_rate=v[2])

    def truth(self) -> GroundTruth:
        ph = self.physics
        q, v = ph.q, ph.v
        com = ph.com()
        pts = ph.points(("hip_point", "head"))
        return GroundTruth(
            t=ph.t, x=q[0], z=q[1], pitch=q[2], hip=q[4], knee=q[3],
            x_rate=v[0], z_rate=v[1], pitch_rate=v[2], hip_rate=v[4], knee_rate=v[3],
            com=com,
            theta_m=ph.theta_m(),
            head_height=pts.z["head"], hip_height=pts.z["hip_point"],
            contacts={n: c.active for n, c in ph.contacts.items()},
            contact_forces={n: (c.fx, c.fz) for n, c in ph.contacts.items()},
            tau=ph.tau_applied,
        )

    # ------------------------------------------------------------------ internals
    def _settle(self) -> tuple:
        """Drop the straight robot lying at the configured pitch onto the ground and let it
        settle with the joints servoed to zero; return the state it comes to rest in."""
        ph = self.physics
        pitch = math.radians(self.cfg.start.pitch_deg)
        ph.set_state([0.0, 0.0, pitch, 0.0, 0.0])
        lowest = min(ph.points().z.values())
        ph.set_state([0.0, -lowest + 1e-3, pitch, 0.0, 0.0])
        for _ in range(int(round(self.cfg.start.settle_time / self.dt))):
            q, v = ph.q, ph.v
            ph.step(-SERVO_K * q[4] - SERVO_B * v[4], -SERVO_K * q[3] - SERVO_B * v[3])
        return ph.save()


def _to_pin(q: list[float]) -> list[float]:
    """[x, z, pitch, hip, knee] -> Pinocchio's [x, z, pitch, knee, hip]."""
    return [q[0], q[1], q[2], q[4], q[3]]
