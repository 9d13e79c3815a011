"""The Gymnasium environment passes Gymnasium's own checker, goes through its wrappers and a
vector env, and behaves as documented: per-step rewards, the fall terminal, seeded starts, the
task rules' outcomes and an image of the robot."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import RecordEpisodeStatistics, TimeLimit

from standup.learning.rewards import SERVO_B, SERVO_K, servo_joint_torque
from standup.sim_bus import gym_env

D = math.radians


def test_registered_with_its_time_limit_and_passes_the_env_checker_with_render():
    spec = gym.spec(gym_env.ENV_ID)
    assert spec.max_episode_steps == 1000                      # 10 s of 10 ms steps
    env = gym.make(gym_env.ENV_ID, render_mode="rgb_array")
    assert isinstance(env, TimeLimit) or any(isinstance(w, TimeLimit) for w in _wrappers(env))
    assert env.metadata["render_modes"] == ["rgb_array"] and env.metadata["render_fps"] == 100
    with warnings.catch_warnings():
        warnings.simplefilter("error")                          # the checker's warnings fail the test
        check_env(env.unwrapped)                                # render check on


def _wrappers(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


def pd_action(obs: np.ndarray, hip_goal: float, knee_goal: float, u_max: float = 24.0) -> np.ndarray:
    """Eq. 3.18's servo without a learned term, as normalised torques, on the observation."""
    _, hip, knee, _, hip_rate, knee_rate = gym_env.physical(obs)
    return np.array([servo_joint_torque(hip_goal, hip, hip_rate, 0.0, SERVO_K, SERVO_B, u_max),
                     servo_joint_torque(knee_goal, knee, knee_rate, 0.0, SERVO_K, SERVO_B, u_max)], np.float32) / u_max


def fold_then(after):
    """The PD servo's own stand-up (bench/e1_paths.py): hip -143 / knee 5 deg until within 7
    deg, then `after(obs)`."""
    folded = []

    def policy(k, obs):
        x = gym_env.physical(obs)
        if not folded and abs(x[1] - D(-143.0)) < D(7.0) and abs(x[2] - D(5.0)) < D(7.0):
            folded.append(k)
        return after(obs) if folded else pd_action(obs, D(-143.0), D(5.0))
    return policy


def run(env, policy, seed: int = 0, steps: int = 1000):
    obs, info = env.reset(seed=seed)
    rewards = []
    for k in range(steps):
        obs, reward, terminated, truncated, info = env.step(policy(k, obs))
        rewards.append(reward)
        if terminated or truncated:
            break
    return rewards, terminated, truncated, info


def test_lying_returns_eq_3_22_per_second_and_the_fall_terminal_is_below_it():
    env = gym.make(gym_env.ENV_ID, time_limit=1.0, max_episode_steps=100)
    u = env.unwrapped
    rewards, terminated, truncated, info = run(env, lambda k, obs: np.zeros(2, np.float32))
    assert truncated and not terminated and len(rewards) == 100 and info["outcome"] == "time limit"
    assert all(-0.011 < r < -0.009 for r in rewards)           # eq. 3.22 lying, about -1 per second, x 10 ms
    # the terminal is below what any 1-s episode can return: eq. 3.22 >= -1.3 per second
    assert u.fall_reward == -1.5 * 1.0 < -1.3
    assert gym.make(gym_env.ENV_ID).unwrapped.fall_reward == -15.0
    assert abs(gym_env.discount() - math.exp(-0.01 / 0.5)) < 1e-12 and 0.980 < gym_env.discount() < 0.981


def test_the_servos_stand_up_is_stood_and_a_collapse_is_a_fall():
    """The PD servo's own stand-up through the env ends as the task rules' "stood"; the same
    fold with the servo let go once risen ends as "fell", with the terminal."""
    env = gym.make(gym_env.ENV_ID)
    rewards, terminated, _, info = run(env, fold_then(lambda obs: pd_action(obs, 0.0, 0.0)))
    assert terminated and info["outcome"] == "stood" and info["success"]
    assert 2.0 <= info["t"] < 4.0                              # up, then held 2 s
    assert all(-0.014 < r <= 0.0 for r in rewards) and -1.0 < sum(rewards)
    rewards, terminated, _, info = run(env, fold_then(lambda obs: np.zeros(2, np.float32)))
    assert terminated and info["outcome"] == "fell" and not info["success"]
    assert -15.02 < rewards[-1] < -15.0 and sum(rewards) < -15.0


def test_resets_are_drawn_by_the_seed_over_lying_states():
    env = gym.make(gym_env.ENV_ID)
    obs = np.array([env.reset(seed=s)[0] for s in range(4)])
    # order 1: the angles in pi rad, the rates in 10 rad/s, within the space's bounds
    assert np.all(np.abs(obs) < 1.0) and env.observation_space.contains(obs[0])
    starts = np.degrees(gym_env.physical(obs))
    assert np.allclose(starts[:, 0], 180.0 * obs[:, 0], rtol=1e-6)
    assert np.all((starts[:, 0] > 104.0) & (starts[:, 0] < 108.0))         # lying on the front
    assert np.all(np.abs(starts[:, 1:3]) < 12.0) and np.all(np.abs(starts[:, 3:]) < 5.0)
    assert len({tuple(s) for s in starts}) == 4                             # four seeds, four starts
    again = np.degrees(gym_env.physical(env.reset(seed=2)[0]))
    assert np.array_equal(again, starts[2])
    # a seed gives the same episode again
    a = [env.reset(seed=5)[0]] + [env.step(np.array([0.5, -0.5], dtype=np.float32))[0] for _ in range(20)]
    b = [env.reset(seed=5)[0]] + [env.step(np.array([0.5, -0.5], dtype=np.float32))[0] for _ in range(20)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_rgb_array_is_an_image_of_the_robot_where_the_simulator_has_it():
    env = gym.make(gym_env.ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    u = env.unwrapped
    # the one kinematics places the robot where the simulator's physics has its points
    t = u.robot.truth()
    places = u.kin.places(t.pitch, t.hip, t.knee, t.x, t.z)
    pts = u.robot.physics.points(("toe", "heel", "knee_point", "hip_point", "head"))
    for n in pts.x:
        assert abs(places[n][0] - pts.x[n]) < 1e-9 and abs(places[n][1] - pts.z[n]) < 1e-9
    lying = env.render()
    assert lying.shape == (240, 400, 3) and lying.dtype == np.uint8
    stand, obs = fold_then(lambda obs: pd_action(obs, 0.0, 0.0)), env.reset(seed=0)[0]
    for k in range(150):                                       # up, into the hold
        obs = env.step(stand(k, obs))[0]
    upright = env.render()

    def head_row(img):
        rows, _ = np.nonzero(np.all(img == gym_env.HEAD, axis=2))
        return rows.mean()

    floor_row = 240 - 24
    assert floor_row - head_row(lying) < 0.1 * 200                       # head on the floor: < 10 cm up
    assert floor_row - head_row(upright) > 0.6 * 200                     # standing: about 0.7 m up
    assert np.count_nonzero(np.all(lying == gym_env.LINK, axis=2)) > 500


def test_through_time_limit_record_episode_statistics_and_a_vector_env():
    env = RecordEpisodeStatistics(gym.make(gym_env.ENV_ID, time_limit=0.3, max_episode_steps=30))
    rewards, _, truncated, info = run(env, lambda k, obs: np.zeros(2, np.float32))
    assert truncated and info["episode"]["l"] == 30 and abs(info["episode"]["r"] - sum(rewards)) < 1e-4
    envs = gym.make_vec(gym_env.ENV_ID, num_envs=2, vectorization_mode="sync", time_limit=0.2,
                        max_episode_steps=20)
    obs, _ = envs.reset(seed=3)
    assert obs.shape == (2, 6) and not np.array_equal(obs[0], obs[1])     # each its own start
    for _ in range(20):
        obs, rewards, terminated, truncated, infos = envs.step(np.zeros((2, 2), np.float32))
    assert truncated.all() and not terminated.any() and list(infos["outcome"]) == ["time limit"] * 2
    obs, *_ = envs.step(np.zeros((2, 2), np.float32))                       # the next step resets both
    assert np.all(np.degrees(gym_env.physical(obs)[:, 0]) > 104.0)
    envs.close()
