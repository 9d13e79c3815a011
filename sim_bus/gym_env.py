"""A Gymnasium environment over the simulated robot: the same physics, sensors and state
estimator the daemon uses, so that third-party RL libraries can be run on our robot.

    import gymnasium as gym
    import standup.sim_bus.gym_env  # registers the id
    env = gym.make("standup/StandUp-v0", render_mode="rgb_array")

- Observation: the lower level's state x = (theta0, theta1, theta2, rates), as estimated from
  the encoder counts and the inclinometer (drivers.estimator), scaled to order 1 for function
  approximators with no input scaling of their own: x / OBS_SCALE, the angles in units of pi
  rad (180 deg), the rates in units of 10 rad/s (the PD servo's stand-up reaches 1.6 of them);
  float32, clipped to the observation space, +-2 (+-360 deg) and +-5 (+-50 rad/s).
  `physical(obs)` gives rad and rad/s back.
- Action: normalised joint torques in [-1, 1]^2 (hip, knee), times u_max (robot.toml's torque_limit), held for
  one controller period (default 10 ms, the thesis's learning step, sec. 3.4) while the physics
  and sensors run at 1 ms.
- Reward: eq. 3.22 on the true state (head height y, theta_m, pitch and hip angle and rates)
  integrated over the step: eq. 3.22 is a rate, reward units per second (it is the r(t) of the
  value's integral, eq. 2.4), so each 1 ms tick adds r dt and a 10 ms step returns about -0.01
  while lying, -10 over a 10-s episode spent lying. A fall or a jump ends the episode with the
  terminal `fall_reward` = -FALL_RATE * time_limit (-15 by default): eq. 3.22 is at least
  -1.3 per second (0.3 y/L >= 0 with the head above the floor, or a few mm into the soft
  contact; 0.3 cos theta_m >= -0.3; the exponential > 0), so no stretch of an episode, lying
  or kicked over, returns -1.5 per second of it, and falling is worse than any way of staying
  down. Why not eq. 3.22's own -1 "fall down": beside per-step rewards of r dt it is worth
  1 s of lying, less than the rest of an episode spent lying, and a return maximiser learns
  to fall at once (so it did with -1 and the unscaled rate, where -1 was one 10-ms step's).
- Discount: the thesis's time constant of the value, tau = 0.5 s (eq. 3.12), is the discount
  per step gamma = exp(-dt / tau) = 0.9802 for dt = 10 ms (eq. 2.4 sampled every dt; appendix
  C's first-order gamma = 1 - dt / tau = 0.98). `discount(dt)` gives it for another period.
  With it the discounted return of the steps approximates the thesis's V of eq. 2.4.
- Termination: the task rules of learning.task decide on the true theta_m and contacts (fell
  or jumped: `fall_reward`; stood: upright on the foot for `hold_time`); truncation at
  `time_limit`, registered as `max_episode_steps` (1000 steps of 10 ms), so Gymnasium's
  TimeLimit ends the episode on the same step. `info["outcome"]`: the rules' verdict
  ("stood", "fell", "jumped"), "time limit" on truncation, None while the trial goes on;
  `info["success"]`: stood; `info["t"]`: s since the trial's start.
- Reset: from a lying robot at rest, drawn by the seed: as the daemon's reset leaves the robot
  (sim_bus.learning_env, Randomization.start_jitter_deg: the servo's goals start up to
  `start_jitter_deg` off the settled joints and move to straight, then hold), with the sensor
  noise drawn from the same generator. `randomization`: each episode's robot drawn as the
  offline learners' (masses, friction, contact, inclinometer and its own start_jitter_deg; no
  bus latencies here).
- Rendering: render_mode "rgb_array" draws the robot from the true state with the project's
  kinematics (drivers.kinematics, the URDF), numpy only: a (240, 400, 3) uint8 image, 200 px
  per metre, the floor at the bottom.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from standup.drivers.estimator import StateEstimator
from standup.learning.rewards import reward_3_22 as plain_reward
from standup.learning.task import Outcome, TaskRules, TrialJudge
from standup.model.chain import PlanarChain
from standup.sim_bus.config import RobotConfig, load_robot_config
from standup.sim_bus.learning_env import Randomization, SimLearningEnv
from standup.sim_bus.robot import GroundTruth
from standup.sim_bus.sensors import SensorModel

ENV_ID = "standup/StandUp-v0"

#: The thesis's time constant of the value function, s (eq. 3.12).
TAU = 0.5
#: Reward units per second of the episode that the fall terminal is worth: below eq. 3.22's
#: floor of -1.3 per second.
FALL_RATE = 1.5
#: Observation units: (theta0, theta1, theta2) in pi rad, their rates in 10 rad/s.
OBS_SCALE = np.array([math.pi] * 3 + [10.0] * 3)
#: The observation space's bound in those units: 2 pi rad, 50 rad/s.
OBS_HIGH = np.array([2.0] * 3 + [5.0] * 3, dtype=np.float32)
#: Default episode and step: 10 s of 10 ms steps.
TIME_LIMIT = 10.0
CONTROL_PERIOD = 0.01


def discount(dt: float = CONTROL_PERIOD, tau: float = TAU) -> float:
    """The discount per step of `dt` s that matches the thesis's time constant tau (eq. 2.4):
    exp(-dt / tau); 0.9802 for 10 ms and tau = 0.5 s."""
    return math.exp(-dt / tau)


def physical(obs: np.ndarray) -> np.ndarray:
    """An observation (or a batch, last axis 6) in rad and rad/s: obs * OBS_SCALE."""
    return np.asarray(obs, dtype=np.float64) * OBS_SCALE


def reward_3_22(t: GroundTruth, total_length: float) -> float:
    """Eq. 3.22 during a trial on the true state, per second (learning.plain.reward_3_22, where
    the reading of the thesis's sin(theta_m) as our cos is explained)."""
    return plain_reward(t.head_height, t.theta_m, t.pitch, t.hip, t.pitch_rate, t.hip_rate, total_length)


class StandUpEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1.0 / CONTROL_PERIOD)}

    def __init__(self, robot_config: RobotConfig | None = None, control_period: float = CONTROL_PERIOD,
                 time_limit: float = TIME_LIMIT, hold_time: float = 2.0, start_jitter_deg: float = 3.0,
                 randomization: Randomization | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        r = randomization if randomization is not None else Randomization(start_jitter_deg=start_jitter_deg)
        if r.sensor_latency_ticks != (0, 0) or r.command_latency_ticks != (0, 0):
            raise ValueError("StandUpEnv: the bus's latencies are not modelled here (sim_bus.learning_env)")
        self.render_mode = render_mode
        self.cfg = robot_config or load_robot_config()
        # The robot and its reset: the offline learners' environment (its stepping is not used).
        self.sim = SimLearningEnv(self.cfg, randomization=r)
        self.robot = self.sim.robot
        self.kin = self.sim.kin
        self.dt = self.robot.dt
        self.ticks = max(1, int(round(control_period / self.dt)))
        self.control_period = self.ticks * self.dt
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.control_period)}
        self._max_ticks = int(round(time_limit / self.dt))
        self.fall_reward = -FALL_RATE * time_limit
        self.judge = TrialJudge(TaskRules(hold_time=hold_time))
        self.u_max = self.cfg.torque_limit
        self.total_length = PlanarChain(self.cfg.model).total_length  # type: ignore[arg-type]  # L, the model's
        self.estimator = StateEstimator(self.dt, self.cfg.sensors.encoder.counts_per_rev)
        self.observation_space = spaces.Box(-OBS_HIGH, OBS_HIGH, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._k = 0
        self._ticks = 0
        self._t0 = 0.0

    def _observe(self) -> np.ndarray:
        s = self.robot.sample_sensors()
        est = self.estimator.update(self._k, s.hip_counts, s.knee_counts, s.pitch, s.pitch_rate)
        self._k += 1
        obs = (np.asarray(est.as_tuple()) / OBS_SCALE).astype(np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self.robot.sensors = SensorModel(self.cfg.sensors, self.dt, np.random.default_rng(rng.integers(2 ** 63)))
        self.sim.reset(rng=rng)
        self._t0 = self.robot.physics.t
        self.estimator.reset()
        self._k = 0
        self._ticks = 0
        self.judge.reset()
        # Two samples before the first observation, so the velocity estimate is defined.
        self._observe()
        obs = self._observe()
        return obs, {"t": 0.0, "outcome": None, "success": False}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        reward = 0.0
        for _ in range(self.ticks):
            self.robot.step(float(a[0]) * self.u_max, float(a[1]) * self.u_max)
            self._ticks += 1
            obs = self._observe()
            t = self.robot.truth()
            reward += reward_3_22(t, self.total_length) * self.dt
            verdict = self.judge.update(t.t - self._t0, t.theta_m, *t.touching())
            if verdict is not None:
                break
        if verdict in (Outcome.FELL, Outcome.JUMPED):
            reward += self.fall_reward
        terminated = verdict is not None
        truncated = bool(not terminated and self._ticks >= self._max_ticks)
        outcome = verdict.value if verdict is not None else ("time limit" if truncated else None)
        info = {"t": t.t - self._t0, "outcome": outcome, "success": verdict is Outcome.STOOD}
        return obs, float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        t = self.robot.truth()
        return draw_robot(self.kin.places(t.pitch, t.hip, t.knee, t.x, t.z))


# ---------------------------------------------------------------------- drawing
SKY, FLOOR, LINK, JOINT, HEAD = (235, 240, 245), (120, 110, 100), (40, 70, 160), (200, 60, 40), (40, 40, 40)
#: The links as drawn: (from, to) of drivers.kinematics.Kinematics.places.
LINKS = (("heel", "toe"), ("ankle", "knee_point"), ("knee_point", "hip_point"), ("hip_point", "head"))


def draw_robot(places: dict[str, tuple[float, float]], height: int = 240, width: int = 400,
               scale: float = 200.0) -> np.ndarray:
    """An RGB image (height, width, 3) of the robot from its frames' world (x, z), m: the floor
    (z = 0) 24 px above the bottom, the view `width / scale` m wide and following the foot."""
    img = np.empty((height, width, 3), np.uint8)
    floor_row = height - 24
    img[:floor_row] = SKY
    img[floor_row:] = FLOOR
    foot_x = 0.5 * (places["toe"][0] + places["heel"][0])
    x0 = foot_x + 0.3 - 0.5 * width / scale           # lying, the head is 0.7 m to +x of the foot

    def px(name: str) -> tuple[float, float]:
        x, z = places[name]
        return floor_row - z * scale, (x - x0) * scale

    radius = 0.012 * scale
    for a, b in LINKS:
        _capsule(img, px(a), px(b), radius, LINK)
    for name in ("ankle", "knee_point", "hip_point"):
        _capsule(img, px(name), px(name), 1.4 * radius, JOINT)
    _capsule(img, px("head"), px("head"), 2.2 * radius, HEAD)
    return img


def _capsule(img: np.ndarray, p: tuple[float, float], q: tuple[float, float], radius: float,
             colour: tuple[int, int, int]) -> None:
    """Fill the pixels within `radius` of the segment p-q ((row, column), px), clipped."""
    h, w = img.shape[:2]
    r0, r1 = int(math.floor(min(p[0], q[0]) - radius)), int(math.ceil(max(p[0], q[0]) + radius)) + 1
    c0, c1 = int(math.floor(min(p[1], q[1]) - radius)), int(math.ceil(max(p[1], q[1]) + radius)) + 1
    r0, r1, c0, c1 = max(r0, 0), min(r1, h), max(c0, 0), min(c1, w)
    if r0 >= r1 or c0 >= c1:
        return
    rows, cols = np.mgrid[r0:r1, c0:c1].astype(np.float64)
    dr, dc = q[0] - p[0], q[1] - p[1]
    n2 = dr * dr + dc * dc
    s = np.clip(((rows - p[0]) * dr + (cols - p[1]) * dc) / n2, 0.0, 1.0) if n2 > 0.0 else 0.0
    d2 = (rows - p[0] - s * dr) ** 2 + (cols - p[1] - s * dc) ** 2
    img[r0:r1, c0:c1][d2 <= radius * radius] = colour


gym.register(id=ENV_ID, entry_point=StandUpEnv, max_episode_steps=int(round(TIME_LIMIT / CONTROL_PERIOD)))
