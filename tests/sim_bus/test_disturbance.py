"""The simulated robot's joint disturbance (sec. 5.5's disturber pushes there: a torque
besides the motors', outside their saturation, applied by the offline environment from a
`DisturbedServoCommand`) and one joint's Coulomb friction drawn on its own (sec. 5.5's robots)."""

from __future__ import annotations

import numpy as np

from standup.learning.episode import DisturbedServoCommand, ServoCommand
from standup.sim_bus.learning_env import Randomization, SimLearningEnv
from standup.sim_bus.robot import SimRobot


def test_the_disturbance_is_a_joint_torque_outside_the_motors_saturation():
    def robot_after(tau, w=0.0):
        robot = SimRobot(seed=0)
        robot.reset()
        for _ in range(20):
            robot.step(tau, 0.0, w, 0.0)
        return np.array(robot.physics.q), robot.physics.tau_applied

    motor_only, clipped = robot_after(24.0), robot_after(34.0)
    np.testing.assert_array_equal(motor_only[0], clipped[0])            # the motor saturates at 24 N m
    beyond = robot_after(24.0, w=10.0)
    assert beyond[1] == (24.0, 0.0) and beyond[0][4] > motor_only[0][4]  # w is not the motor's: it adds
    np.testing.assert_array_equal(robot_after(20.0, w=-10.0)[0], robot_after(10.0)[0])

    def hip_after(cmd):
        env = SimLearningEnv(seed=0)
        env.reset()
        for _ in range(5):
            obs = env.advance(cmd)
        return obs.x[1]

    # the offline environment applies a command's disturbance, and no disturbance is the plain command
    plain = hip_after(ServoCommand(-1.0, 0.0))
    assert hip_after(DisturbedServoCommand(-1.0, 0.0, 0.0, 0.0, -10.0, 0.0)) < plain
    assert hip_after(DisturbedServoCommand(-1.0, 0.0, 0.0, 0.0, 0.0, 0.0)) == plain


def test_one_joints_coulomb_friction_is_drawn_alone():
    env = SimLearningEnv(seed=0, randomization=Randomization(hip_coulomb=(0.5, 0.5)))
    env.reset()
    assert dict(env.robot.physics.params.coulomb) == {"hip": 0.5, "knee": 0.0}     # robot.toml's knee
    both = SimLearningEnv(seed=0, randomization=Randomization(coulomb=(0.2, 0.2), knee_coulomb=(3.0, 3.0)))
    both.reset()
    assert dict(both.robot.physics.params.coulomb) == {"hip": 0.2, "knee": 3.0}
