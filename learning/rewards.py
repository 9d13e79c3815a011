"""The learners' rewards and the servo law they shape, one function per equation of the thesis.

Upper level, chapter 3: R(T) = R_main + R_sub (eq. 3.8), R_main (3.9), R_sub (3.10). Lower level:
the reward rate toward a sub-goal (3.19, the same as 4.42) and the match of the rates at a reached
sub-goal to a desired-velocity memory (3.20's upper part) and to standing still at the final goal
(4.43). The plain actor-critic's hand-crafted reward (3.22). The servo of eq. 3.18, which every
runner (the offline environment, the daemon's learned controller) applies each tick toward the
learner's sub-goal. Chapter 4's height reward r = 3.0 y/h (4.40) is summed inside the agents'
option returns (learning.hierarchy, learning.imitation), where its factors are in the order the
discounting needs. The linear term 4.41 is the actor's (learning.actor_critic).

Pure floats and numpy; the agents call these functions and tests/learning/test_rewards.py tests
them.
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np

D = math.pi / 180.0

# The servo gains of eq. 3.18, k = 0.26 N m/deg and b = 0.017 N m s/deg, in SI (N m/rad, N m s/rad).
SERVO_K = math.degrees(0.26)
SERVO_B = math.degrees(0.017)


def servo_joint_torque(goal: float, angle: float, rate: float, feedback: float, k: float, b: float,
                       u_max: float) -> float:
    """eq. 3.18 for one joint in floats, N m: u_max h((k (goal - angle) - b rate) / u_max + feedback)
    with h(x) = (2/pi) arctan((pi/2) x) (learning.actor_critic.h, in floats).
    Angles in rad, rate in rad/s, feedback (the learned term plus exploration) in units of u_max."""
    a = (k * (goal - angle) - b * rate) / u_max + feedback
    return u_max * (2.0 / math.pi) * math.atan(0.5 * math.pi * a)


class SubgoalResult(str, Enum):
    """How one upper-level step ended, for R_sub (eq. 3.10)."""

    FINAL_GOAL = "final_goal"
    SUBGOAL = "subgoal"
    FAILURE = "failure"


def r_main(stood_up: bool) -> float:
    """R_main of eq. 3.9: 1 on success of stand-up, else 0."""
    return 1.0 if stood_up else 0.0


def r_sub(result: SubgoalResult, head_height: float, total_length: float) -> float:
    """R_sub of eq. 3.10: 1 at the final goal, 0.25 (Y/L + 1) at a sub-goal, 0 on failure.

    Args:
        head_height: Y, the head's height at the sub-goal posture, m.
        total_length: L, the robot's total length, m.
    """
    if result is SubgoalResult.FINAL_GOAL:
        return 1.0
    if result is SubgoalResult.FAILURE:
        return 0.0
    if not (total_length > 0.0 and math.isfinite(head_height)):
        raise ValueError(
            f"r_sub: expected total_length > 0 and a finite head_height, got {total_length}, "
            f"{head_height}"
        )
    return 0.25 * (head_height / total_length + 1.0)


def upper_reward(
    result: SubgoalResult, stood_up: bool, head_height: float, total_length: float
) -> float:
    """R(T) = R_main + R_sub (eq. 3.8)."""
    return r_main(stood_up) + r_sub(result, head_height, total_length)


def reward_3_22(head_height: float, theta_m: float, theta0: float, theta1: float, theta0_dot: float,
                theta1_dot: float, total_length: float, s_theta: float = 60.0 * D,
                s_thetadot: float = 240.0 * D) -> float:
    """The hand-crafted reward of eq. 3.22 during a trial, reward units per second.

    Args:
        head_height: y, m. theta_m: centre-of-mass angle from the vertical, rad.
        theta0, theta1: pitch of the shank and hip angle, rad (0 upright and straight).
        theta0_dot, theta1_dot: their rates, rad/s. total_length: L, m.
        s_theta: width, rad (60 deg). s_thetadot: width, rad/s (240 deg/s).
    """
    shape = (theta0 ** 2 + theta1 ** 2) / s_theta ** 2 + (theta0_dot ** 2 + theta1_dot ** 2) / s_thetadot ** 2
    return 0.3 * head_height / total_length + 0.3 * math.cos(theta_m) + 0.4 * math.exp(-shape) - 1.0


def goal_reward(distance: float, s_theta: float) -> float:
    """The lower level's reward rate toward its sub-goal, eq. 3.19 (= 4.42), 1/s:
    exp(-|theta - U|^2 / s_theta^2) - 1, with `distance` = |theta - U| and s_theta in rad."""
    return math.exp(-distance ** 2 / s_theta ** 2) - 1.0


def rate_match(rates: np.ndarray, memory: np.ndarray, s_thetadot: float) -> float:
    """The terminal reward at a reached sub-goal, the upper part of eq. 3.20:
    exp(-|theta_dot - memory|^2 / s_thetadot^2), rates and the module's desired-velocity memory in
    rad/s, s_thetadot in rad/s."""
    return math.exp(-float(np.sum((rates - memory) ** 2)) / s_thetadot ** 2)


def stillness(rates: np.ndarray, s_thetadot: float) -> float:
    """The final goal's terminal reward of eq. 4.43, the rates' match to standing still:
    exp(-|theta_dot|^2 / s_thetadot^2), rad/s."""
    return math.exp(-float(rates @ rates) / s_thetadot ** 2)
