"""The learners' rewards and servo law (learning.rewards): eqs. 3.8-3.10, 3.18-3.20, 3.22, 4.43,
the functions the agents call."""

import math

import numpy as np
import pytest

from standup.learning.actor_critic import h
from standup.learning.rewards import (
    SERVO_B,
    SERVO_K,
    SubgoalResult,
    goal_reward,
    r_main,
    r_sub,
    rate_match,
    reward_3_22,
    servo_joint_torque,
    stillness,
    upper_reward,
)
from standup.model.robot import load_robot_model

D = math.pi / 180
_ROBOT = load_robot_model()
U_MAX = _ROBOT.torque_limit     # 24 N m (sec. 3.2.3)
L = _ROBOT.total_length         # 0.7 m


def test_servo_eq_3_18_in_si_units():
    assert SERVO_K * math.radians(1.0) == pytest.approx(0.26)
    assert SERVO_B * math.radians(1.0) == pytest.approx(0.017)
    assert servo_joint_torque(0.0, 0.0, 0.0, 0.0, SERVO_K, SERVO_B, U_MAX) == 0.0
    # 1 deg of error with no learned term: about 0.26 N m (h is the identity near 0).
    one_deg = math.radians(1.0)
    assert servo_joint_torque(one_deg, 0.0, 0.0, 0.0, SERVO_K, SERVO_B, U_MAX) == pytest.approx(0.26, rel=1e-3)
    assert servo_joint_torque(0.0, 0.0, one_deg, 0.0, SERVO_K, SERVO_B, U_MAX) == pytest.approx(-0.017, rel=1e-3)
    # The learned and noise terms are in units of u_max and add before the saturation.
    assert servo_joint_torque(0.0, 0.0, 0.0, 0.3, SERVO_K, SERVO_B, U_MAX) == pytest.approx(U_MAX * float(h(0.3)))
    # A 150 deg error (39 N m of servo command) is squashed below u_max = 24 N m.
    big = servo_joint_torque(math.radians(150.0), 0.0, 0.0, 0.0, SERVO_K, SERVO_B, U_MAX)
    assert big == pytest.approx(U_MAX * float(h(150 * 0.26 / U_MAX))) and big < U_MAX


def test_lower_level_rewards_eqs_3_19_3_20_4_43():
    s_theta, s_rate = math.radians(30.0), math.radians(60.0)
    assert goal_reward(0.0, s_theta) == 0.0                                 # at the sub-goal
    assert goal_reward(s_theta, s_theta) == pytest.approx(math.exp(-1.0) - 1.0)
    rates, memory = np.array([0.1, -0.2, 0.3]), np.array([0.1, 0.0, 0.3])
    assert rate_match(rates, memory, s_rate) == pytest.approx(math.exp(-0.04 / s_rate ** 2))
    assert rate_match(memory, memory, s_rate) == 1.0
    assert stillness(rates, s_rate) == pytest.approx(math.exp(-0.14 / s_rate ** 2))
    assert stillness(np.zeros(3), s_rate) == 1.0


def test_upper_rewards_eqs_3_8_to_3_10():
    length = 0.7
    assert r_main(True) == 1.0 and r_main(False) == 0.0
    assert r_sub(SubgoalResult.FINAL_GOAL, 0.7, length) == 1.0
    assert r_sub(SubgoalResult.FAILURE, 0.7, length) == 0.0
    assert r_sub(SubgoalResult.SUBGOAL, 0.0, length) == pytest.approx(0.25)  # head on the floor
    assert r_sub(SubgoalResult.SUBGOAL, 0.35, length) == pytest.approx(0.375)
    assert r_sub(SubgoalResult.SUBGOAL, length, length) == pytest.approx(0.5)  # "less than 0.5"
    assert upper_reward(SubgoalResult.FINAL_GOAL, True, 0.7, length) == 2.0
    assert upper_reward(SubgoalResult.FINAL_GOAL, False, 0.7, length) == 1.0
    assert upper_reward(SubgoalResult.FAILURE, False, 0.1, length) == 0.0
    with pytest.raises(ValueError, match="total_length"):
        r_sub(SubgoalResult.SUBGOAL, 0.1, 0.0)


def test_reward_3_22_on_hand_made_states():
    # upright and still: 0.3 + 0.3 + 0.4 - 1 = 0, the largest value
    assert reward_3_22(L, 0.0, 0.0, 0.0, 0.0, 0.0, L) == pytest.approx(0.0, abs=1e-12)
    # lying flat: no height, theta_m = 90 deg (cos 0), pitch 90 deg: 0.4 exp(-(90/60)^2) - 1
    lying = reward_3_22(0.0, 90 * D, 90 * D, 0.0, 0.0, 0.0, L)
    assert lying == pytest.approx(0.4 * math.exp(-2.25) - 1.0)
    # half-way: head at L/2, theta_m = 60 deg, pitch 30 deg, hip -60 deg, 120 and 240 deg/s
    mid = reward_3_22(L / 2, 60 * D, 30 * D, -60 * D, 120 * D, 240 * D, L)
    shape = (30 ** 2 + 60 ** 2) / 60 ** 2 + (120 ** 2 + 240 ** 2) / 240 ** 2
    assert mid == pytest.approx(0.15 + 0.3 * 0.5 + 0.4 * math.exp(-shape) - 1.0)
    assert lying < mid < 0.0


def test_gym_env_uses_the_same_reward():
    from standup.sim_bus import gym_env
    from standup.sim_bus.robot import GroundTruth

    t = GroundTruth(t=0.0, x=0.0, z=0.0, pitch=0.3, hip=-1.0, knee=0.0, x_rate=0.0, z_rate=0.0,
                    pitch_rate=1.0, hip_rate=-2.0, knee_rate=0.0, com=(0.0, 0.2), theta_m=0.5,
                    head_height=0.4, hip_height=0.3, contacts={}, contact_forces={}, tau=(0.0, 0.0))
    assert gym_env.reward_3_22(t, L) == reward_3_22(0.4, 0.5, 0.3, -1.0, 1.0, -2.0, L)
