"""The offline learning environment: the simulated robot with the daemon's sensor path
(sensor models -> state estimator -> kinematics), fast, without a bus.

A trial goes through learning.trial's `TrialStepper`, the one the daemon runs (daemon/controllers/learned.py):
each `advance` holds the command and runs 1 ms ticks of eq. 3.18 on the state estimate until the
learner is due (`learning_dt / dt` ticks, sec. 3.4: servo 1 ms, learning 10 ms, or earlier when
the task rules, judging every tick from kinematics on the estimate, decide the trial).
`one_joint` is the robot of sec. 3.3.2 (Fig. 3.8): the knee is servoed stiffly to 0 and the
learner drives the hip alone.

On the builtin engine a servo command's ticks run compiled, in one call per learning step
(sim_bus.ticks: the sensors, estimator, task rules and servo with the physics step, the same
numbers as these objects' Python methods, whose state it reads and writes back); why: per tick,
the Python calls cost as much as the learners' step. `compiled = False` runs them in Python.

A `TorqueCommand` (the plain actor-critic of sec. 3.3.3) is applied as torques, no servo. Its
`hip_range` is a software stop in the motor command: beyond the range, the one-sided
spring-damper of the robot's mechanical stops ([joint_stops], 300 N m/rad, 3 N m s/rad) on the
encoder angle and estimated rate is added to the commanded torque before the motor's +-24 N m
saturation. Why in the motor and not a mechanical stop: the physics' stops are the robot's
(+-150 deg, symmetric) and the thesis only says it "limited the range of joint angle"; a motor
stop is what the real robot could do too. Against a full 24 N m push the stop saturates at
about 4.6 deg past the limit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from standup.drivers.estimator import StateEstimator
from standup.drivers.kinematics import Kinematics
from standup.learning.episode import Command, DisturbedServoCommand, Observation, ServoCommand, TorqueCommand, knee_lock_torque
from standup.learning.rewards import servo_joint_torque
from standup.learning.task import Outcome, TaskRules
from standup.learning.trial import TrialStepper
from standup.sim_bus import ticks
from standup.sim_bus.config import RobotConfig, load_robot_config
from standup.sim_bus.physics import Physics
from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot, Snapshot
from standup.sim_bus.sensors import SensorSample

_OUTCOMES = (None, Outcome.STOOD, Outcome.FELL, Outcome.JUMPED)       # sim_bus.ticks' codes
_CODES = {o: float(i) for i, o in enumerate(_OUTCOMES)}


@dataclass(frozen=True)
class Randomization:
    """Each trial's robot drawn around the configured one, so that what is learned is not a
    property of one body or one contact law: every link's mass (and inertia) times a factor in
    [1 - mass, 1 + mass], each joint's viscous and Coulomb friction and the ground's Coulomb
    coefficient uniform in their ranges, the contact law's stiffness (normal and tangential
    alike) and damping drawn log-uniformly in theirs (a floor's softness spans decades), and
    the inclinometer's bias, noise and bandwidth (what one real sensor differs from another
    by). Zero widths and None leave the configured robot."""

    mass: float = 0.0                                   # relative half-width
    viscous: tuple[float, float] | None = None          # N m s/rad, both joints
    coulomb: tuple[float, float] | None = None          # N m, both joints
    hip_coulomb: tuple[float, float] | None = None      # N m, the hip alone (over `coulomb`)
    knee_coulomb: tuple[float, float] | None = None     # N m, the knee alone (over `coulomb`)
    friction: tuple[float, float] | None = None         # ground mu
    contact_stiffness: tuple[float, float] | None = None  # N/m, normal and tangential springs
    contact_damping: tuple[float, float] | None = None  # N s/m, normal (tangential x 0.6, as robot.toml)
    pitch_bias_deg: tuple[float, float] | None = None   # inclinometer pitch bias, deg
    rate_bias_deg_s: tuple[float, float] | None = None  # its rate bias, deg/s
    pitch_noise_deg: tuple[float, float] | None = None  # its noise standard deviations
    rate_noise_deg_s: tuple[float, float] | None = None
    inclinometer_hz: tuple[float, float] | None = None  # its bandwidth, Hz
    start_jitter_deg: float = 0.0                       # the start pose, see SimLearningEnv.reset
    sensor_latency_ticks: tuple[int, int] = (0, 0)      # inclusive range, drawn per trial
    command_latency_ticks: tuple[int, int] = (0, 0)

    def validate(self) -> None:
        for name in ("contact_stiffness", "contact_damping"):
            r = getattr(self, name)
            if r is not None and not 0.0 < r[0] <= r[1]:
                raise ValueError(f"{name}: expected 0 < low <= high, got {list(r)}")

    def latencies(self, rng: np.random.Generator) -> tuple[int, int]:
        (s0, s1), (c0, c1) = self.sensor_latency_ticks, self.command_latency_ticks
        return int(rng.integers(s0, s1 + 1)), int(rng.integers(c0, c1 + 1))

    def draw(self, robot: SimRobot, masses0: dict[str, float], rng: np.random.Generator) -> None:
        changes: dict[str, object] = {}
        if self.mass > 0.0:
            changes["masses"] = {n: m * rng.uniform(1.0 - self.mass, 1.0 + self.mass) for n, m in masses0.items()}
        for key, rng_range in (("viscous", self.viscous), ("coulomb", self.coulomb)):
            if rng_range is not None:
                changes[key] = {j: rng.uniform(*rng_range) for j in ("hip", "knee")}
        # one joint's Coulomb friction on its own (sec. 5.5: the hip's 0.5 N m nominal, 3.0 new)
        for joint, rng_range in (("hip", self.hip_coulomb), ("knee", self.knee_coulomb)):
            if rng_range is not None:
                base = changes.get("coulomb") or dict(robot.physics.params.coulomb)
                changes["coulomb"] = {**base, joint: rng.uniform(*rng_range)}
        if self.friction is not None:
            changes["friction"] = rng.uniform(*self.friction)
        if self.contact_stiffness is not None:
            k = math.exp(rng.uniform(*np.log(self.contact_stiffness)))
            changes["normal_stiffness"] = changes["tangential_stiffness"] = k
        if self.contact_damping is not None:
            d = math.exp(rng.uniform(*np.log(self.contact_damping)))
            changes["normal_damping"], changes["tangential_damping"] = d, 0.6 * d
        if changes:
            robot.set_params(**changes)
        sensors = robot.sensors
        for attr, rng_range in (("pitch_bias", self.pitch_bias_deg), ("rate_bias", self.rate_bias_deg_s),
                                ("pitch_noise", self.pitch_noise_deg), ("rate_noise", self.rate_noise_deg_s)):
            if rng_range is not None:
                setattr(sensors, attr, math.radians(rng.uniform(*rng_range)))
        if self.inclinometer_hz is not None:
            sensors.alpha = 1.0 - math.exp(-2.0 * math.pi * rng.uniform(*self.inclinometer_hz) * robot.dt)


#: A start like the daemon's reset (Randomization.start_jitter_deg): the servo's goal speed
#: (daemon.toml [learning] reset_speed_deg_s), rad/s, and how long it then holds straight
#: (rest_time), s
RESET_SPEED = np.radians(20.0)
START_HOLD_S = 1.0


class SimLearningEnv:
    #: Run a servo command's ticks compiled (sim_bus.ticks; the builtin engine); False: in
    #: Python, tick by tick (the same numbers, tests/sim_bus/test_ticks.py).
    compiled = True

    def __init__(self, robot_config: RobotConfig | None = None, seed: int = 0, one_joint: bool = False,
                 learning_dt: float = 0.01, rules: TaskRules = TaskRules(),
                 servo_k: float = SERVO_K, servo_b: float = SERVO_B, velocity_cutoff_hz: float = 80.0,
                 randomization: Randomization | None = None,
                 sensor_latency_ticks: int = 0, command_latency_ticks: int = 0,
                 engine: str = "builtin") -> None:
        self.cfg = robot_config or load_robot_config()
        self.robot = SimRobot(self.cfg, seed=seed, engine=engine)
        self.randomization = randomization
        self._masses0 = dict(self.robot.physics.params.masses)
        self._rng = np.random.default_rng([seed, 0x5EED])
        # the bus's latencies, as sim.toml's [nodes] (sensor frames carry what was measured
        # this many ticks earlier; a command reaches the motors this many ticks late)
        self.latency = (sensor_latency_ticks, command_latency_ticks)
        self._samples: deque = deque()
        self._torques: deque = deque()
        self.dt = self.robot.dt
        self.ticks = int(round(learning_dt / self.dt))
        self.learning_dt = self.ticks * self.dt
        self.one_joint = one_joint
        self.k, self.b = servo_k, servo_b
        self.u_max = self.cfg.torque_limit
        self.kin = Kinematics(self.cfg.model.path)  # type: ignore[union-attr]
        self.estimator = StateEstimator(self.dt, self.cfg.sensors.encoder.counts_per_rev, velocity_cutoff_hz)
        self.trial = TrialStepper(self.kin, self.ticks, rules, servo_k, servo_b, self.u_max, one_joint)
        self.k_tick = 0
        self._f = np.zeros(ticks.SIZE)

    def reset(self, start: Snapshot | None = None, rng: np.random.Generator | None = None) -> Observation:
        """A new trial from the lying robot at rest. With `Randomization.start_jitter_deg`, from
        where a reset like the daemon's leaves it (daemon/sessions/session.py: the PD servo's goals move
        at RESET_SPEED from where the joints are to straight, then hold them until at rest):
        here from up to that many degrees off the joints' angles, then START_HOLD_S straight.
        Why: the daemon's resets left the nominal robot 0.4-0.6 deg in pitch and 0.5-0.9 deg in
        the joints from the settled pose offline trials started from, and the stand-up's outcome
        is chaotic in small changes (docs/DESIGN.md): learning from one exact start learns that
        start. `start`: from exactly there instead (SimRobot.snapshot; the robot's parameters
        stay as they are). `rng`: draw this trial's robot and start from that generator instead of
        the environment's own (sim_bus.gym_env: the generator Gymnasium's `reset(seed=...)` seeds)."""
        r = self.randomization
        rng = rng if rng is not None else self._rng
        if r is not None and start is None:
            r.draw(self.robot, self._masses0, rng)
            self.latency = r.latencies(rng)
        self._samples.clear()
        self._torques.clear()
        if start is not None:
            self.robot.restore(start)
        else:
            self.robot.reset()
            if self.one_joint:
                self._settle_locked()
            elif r is not None and r.start_jitter_deg > 0.0:
                self._reset_like_the_daemon(r.start_jitter_deg, rng)
        self.estimator.reset()
        self.k_tick = 0
        self._sense()
        return self.trial.begin(self._estimate(), self.robot.physics.t)

    def _estimate(self):
        return self.estimator.estimate(self.k_tick)

    def _reset_like_the_daemon(self, jitter_deg: float, rng: np.random.Generator) -> None:
        self.estimator.reset()
        self._sense()
        est = self.estimator
        goal = np.array((est.hip.angle_last, est.knee.angle_last)) + np.radians(
            rng.uniform(-jitter_deg, jitter_deg, 2))
        step = RESET_SPEED * self.dt
        held = 0.0
        while held < START_HOLD_S:
            goal -= np.clip(goal, -step, step)
            if not goal.any():
                held += self.dt
            self._tick(float(goal[0]), float(goal[1]), 0.0, 0.0)
        self._samples.clear()
        self._torques.clear()

    def _settle_locked(self) -> None:
        # The one-joint robot lies with its knee servoed straight, not sagging.
        for _ in range(500):
            self._tick(0.0, 0.0, 0.0, 0.0, settle=True)

    def _sense(self) -> None:
        s = self.robot.sample_sensors()
        if self.latency[0]:
            # the sample of `latency` ticks ago (the first one until there is such)
            self._samples.append(s)
            s = self._samples.popleft() if len(self._samples) > self.latency[0] else self._samples[0]
        self.estimator.feed(self.k_tick, s.hip_counts, s.knee_counts, s.pitch, s.pitch_rate)
        self.k_tick += 1

    def _tick(self, gh: float, gk: float, fh: float, fk: float, settle: bool = False) -> None:
        est = self.estimator
        hip, knee = est.hip.angle_last, est.knee.angle_last
        if settle:
            # both joints held straight, stiffly (the lying one-joint robot)
            tau_h, tau_k = knee_lock_torque(hip, est.hip.rate), knee_lock_torque(knee, est.knee.rate)
        else:
            tau_h = servo_joint_torque(gh, hip, est.hip.rate, fh, self.k, self.b, self.u_max)
            tau_k = (knee_lock_torque(knee, est.knee.rate) if self.one_joint else
                     servo_joint_torque(gk, knee, est.knee.rate, fk, self.k, self.b, self.u_max))
        self._step(tau_h, tau_k)

    def _step(self, tau_h: float, tau_k: float, w: tuple[float, float] = (0.0, 0.0)) -> None:
        """One tick of the motors with the torques computed `command latency` ticks ago (zero
        until the first arrives, as a driver that has had no command yet), then sense. `w`:
        torques at the joints besides the motors' (N m, sec. 5.5's disturbance), at once: the
        world's push does not wait for the bus."""
        if self.latency[1]:
            self._torques.append((tau_h, tau_k))
            tau_h, tau_k = self._torques.popleft() if len(self._torques) > self.latency[1] else (0.0, 0.0)
        self.robot.step(tau_h, tau_k, *w)
        self._sense()

    def _tick_torque(self, c: TorqueCommand) -> None:
        est = self.estimator
        hip, knee = est.hip.angle_last, est.knee.angle_last
        tau_h = c.hip
        if c.hip_range is not None:
            lo, hi = c.hip_range
            over = hip - hi if hip > hi else (hip - lo if hip < lo else 0.0)
            if over != 0.0:
                stops = self.cfg.joint_stops
                push = -stops.stiffness * over - stops.damping * est.hip.rate
                # pushes back, never pulls the joint out (as the mechanical stops)
                tau_h += min(push, 0.0) if over > 0.0 else max(push, 0.0)
        tau_k = knee_lock_torque(knee, est.knee.rate) if self.one_joint else c.knee
        u = self.u_max
        self._step(max(-u, min(u, tau_h)), max(-u, min(u, tau_k)))

    def advance(self, command: Command) -> Observation:
        c = command
        trial = self.trial
        if trial.outcome is not None:
            raise RuntimeError("SimLearningEnv.advance: the trial is decided (reset for a new one)")
        trial.hold(c)
        torque = isinstance(c, TorqueCommand)
        if (self.compiled and not torque and type(self.robot.physics) is Physics
                and self.robot.sensors._pitch_f is not None):
            return self._advance_compiled(c)
        w = (c.hip_disturbance, c.knee_disturbance) if isinstance(c, DisturbedServoCommand) else (0.0, 0.0)
        ph = self.robot.physics
        est = self._estimate()
        while True:
            if torque:
                self._tick_torque(c)
            else:
                self._step(*trial.torques(est), w)
            est = self._estimate()
            obs = trial.observe(est, ph.t)
            if obs is not None:
                return obs

    def _advance_compiled(self, c: ServoCommand) -> Observation:
        """`advance`'s ticks under a servo command in one compiled call (sim_bus.ticks, the same
        numbers as the Python path): the objects' state goes in, and comes back out."""
        trial, judge, kin = self.trial, self.trial.judge, self.kin
        ph, sensors, est = self.robot.physics, self.robot.sensors, self.estimator
        hip, knee, rules, d = est.hip, est.knee, judge.rules, judge._readings
        theta, s_lat, c_lat = judge._theta_m, self.latency[0], self.latency[1]
        w = (c.hip_disturbance, c.knee_disturbance) if isinstance(c, DisturbedServoCommand) else (0.0, 0.0)
        nan = math.nan
        f = self._f
        f[:] = (
            c.hip_goal, c.knee_goal, c.hip_feedback, c.knee_feedback, w[0], w[1], trial.k, trial.b, trial.u_max,
            trial.one_joint,
            ph.t, ph.dt, ph.substeps, ph.params.torque_limit, ph.tau_applied[0], ph.tau_applied[1],
            sensors._pitch_f, sensors._rate_f, sensors.alpha, sensors.pitch_noise, sensors.pitch_bias,
            sensors.rate_noise, sensors.rate_bias, sensors.hip_offset, sensors.knee_offset,
            sensors.cfg.encoder.counts_per_rev, sensors._i,
            est.rad_per_count, est.hip_offset, est.knee_offset, est.pitch_bias, hip.dt,
            hip._a1, hip.tau, nan if hip.k_last is None else hip.k_last, hip.angle_last, hip.rate, hip.samples,
            knee._a1, knee.tau, nan if knee.k_last is None else knee.k_last, knee.angle_last, knee.rate,
            knee.samples,
            est.pitch, est.pitch_rate, est.pitch_samples, self.k_tick,
            s_lat, c_lat, len(self._samples), len(self._torques),
            trial._since, trial.period, trial._t0,
            rules.risen_theta_m, rules.upright_theta_m, rules.hold_time, rules.max_airborne, rules.lift_height,
            rules.debounce, kin.contact_height,
            judge.risen, judge._hip_up, judge._head_up,
            d[0].value, d[1].value, d[2].value, d[3].value, d[4].value, d[5].value,
            *(nan if r._since is None else r._since for r in d),
            theta.turns, nan if theta._last is None else theta._last,
            nan if judge._airborne_since is None else judge._airborne_since,
            nan if judge._upright_since is None else judge._upright_since, _CODES[judge.outcome],
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        samples = np.zeros((s_lat + 1, 4))
        for i, smp in enumerate(self._samples):
            samples[i] = (smp.hip_counts, smp.knee_counts, smp.pitch, smp.pitch_rate)
        torques = np.zeros((c_lat + 1, 2))
        for i, tau in enumerate(self._torques):
            torques[i] = tau
        while ticks.run(f, ph._state, ph._contact_rows, ph._geometry, ph._bodies, ph._params, kin._chain,
                        kin._frames, sensors.block, samples, torques) == ticks.NEED_NOISE:
            sensors.next_block()
            f[ticks.IX["noise_i"]] = 0.0
        (_, _, _, _, _, _, _, _, _, _,
         ph.t, _, _, _, tau_h, tau_k,
         sensors._pitch_f, sensors._rate_f, _, _, _, _, _, _, _, _, noise_i,
         _, _, _, _, _,
         _, _, hip_k, hip.angle_last, hip.rate, hip_n,
         _, _, knee_k, knee.angle_last, knee.rate, knee_n,
         est.pitch, est.pitch_rate, pitch_n, k_tick,
         _, _, n_samples, n_torques,
         since, _, _,
         _, _, _, _, _, _, _,
         risen, hip_up, head_up, v0, v1, v2, v3, v4, v5, s0, s1, s2, s3, s4, s5,
         turns, theta_last, airborne, upright, outcome,
         theta_m, head, hip_height, *above) = f.tolist()
        ph.tau_applied = (tau_h, tau_k)
        sensors._i = int(noise_i)
        hip.k_last, hip.samples = int(hip_k), int(hip_n)
        knee.k_last, knee.samples = int(knee_k), int(knee_n)
        est.pitch_samples, self.k_tick, trial._since = int(pitch_n), int(k_tick), int(since)
        if s_lat:
            self._samples = deque(SensorSample(int(r[0]), int(r[1]), float(r[2]), float(r[3]))
                                  for r in samples[:int(n_samples)])
        if c_lat:
            self._torques = deque((float(r[0]), float(r[1])) for r in torques[:int(n_torques)])
        judge.risen, judge._hip_up, judge._head_up = risen != 0.0, hip_up != 0.0, head_up != 0.0
        for r, v, t in zip(d, (v0, v1, v2, v3, v4, v5), (s0, s1, s2, s3, s4, s5)):
            r.value, r._since = v != 0.0, None if math.isnan(t) else t
        theta.turns, theta._last = int(turns), None if math.isnan(theta_last) else theta_last
        judge._airborne_since = None if math.isnan(airborne) else airborne
        judge._upright_since = None if math.isnan(upright) else upright
        judge.outcome = trial.outcome = _OUTCOMES[int(outcome)]
        kin._above = above
        return trial._observation(est.estimate(self.k_tick), ph.t, (theta_m, head, hip_height))
