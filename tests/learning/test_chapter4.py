"""Chapter 4's learner: SMDP Q-learning in continuous time (4.35, 4.40), the actor's linear term
(4.41) and the final option learning through the hold, on hand-made observations."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from standup.learning.actor_critic import ActorCritic, ActorCriticParams
from standup.learning.episode import Observation
from standup.learning.hierarchy import SHORT, HierarchicalAgent, HRLParams, agent_state, restore_agent
from standup.learning.ingnet import INGnetParams
from standup.learning.qlambda import QLambda, QLambdaParams
from standup.learning.task import Outcome
from tests.learners import equal_generations
from tests.robot_constants import U_MAX, robot

D = math.pi / 180


def obs(t, theta_m_deg, hip_deg, knee_deg, rates=(0.0, 0.0, 0.0), head=0.0, pitch_deg=100.0, outcome=None):
    x = np.array([pitch_deg * D, hip_deg * D, knee_deg * D, *rates])
    return Observation(t, x, theta_m_deg * D, head, outcome)


SMDP = robot(HRLParams(upper="smdp", upper_tau=1.0, qlambda=QLambdaParams(lam=0.0)))


def test_discount_replaces_gamma_for_one_transition():
    q = QLambda(QLambdaParams(lam=0.0, alpha=0.5), np.ones((2, 1), bool))
    q.q[1, 0] = 2.0
    q.update(0, 0, 1.0, 1, discount=0.25)
    assert q.q[0, 0] == pytest.approx(0.5 * (1.0 + 0.25 * 2.0))
    with pytest.raises(ValueError, match="discount"):
        q.update(0, 0, 1.0, 1, discount=1.5)


def test_smdp_option_return_is_the_discounted_height_reward():
    agent = HierarchicalAgent(SMDP, np.random.default_rng(3))
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0))
    start, action = agent.cell, agent.action
    goal = np.degrees(agent.grid.point(agent.goal_cell))
    heads = (0.07, 0.14, 0.21)
    expected = 0.0
    for i, h in enumerate(heads[:-1]):
        agent.step(obs(0.01 * (i + 1), 98.0, 6.0, 9.0, head=h))
        expected += math.exp(-0.01 * i) * 3.0 * h / 0.70 * 0.01        # 4.20 with r = 3.0 y/h (4.40)
    assert agent.option_return == pytest.approx(expected)
    assert np.all(agent.q.q == 0.0)
    agent.step(obs(0.03, goal[0], goal[1], goal[2], head=heads[-1]))   # the sub-goal: Q moves
    expected += math.exp(-0.02) * 3.0 * heads[-1] / 0.70 * 0.01
    # eq. 4.35 with alpha 0.1 and every Q still 0: the option's return alone
    assert agent.q.q[start, action] == pytest.approx(0.1 * expected)
    assert agent.T == 2 and agent.option_return == 0.0


def test_smdp_stand_up_is_worth_standing_on_and_a_fall_lying_on():
    p = robot(HRLParams(upper="smdp", upper_tau=0.5, qlambda=QLambdaParams(lam=0.0)))
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0))
    s, u = agent.cell, agent.action
    agent.goal_cell = agent.final_cell          # as if the final goal's option drove: a stand-up
    agent.step(obs(0.5, 98.0, 6.0, 9.0, head=0.0, outcome=Outcome.STOOD))
    # no height reward earned (head 0); the terminal value 3.0 tau_u discounted by e^{-0.5/0.5}
    assert agent.q.q[s, u] == pytest.approx(0.1 * math.exp(-1.0) * 3.0 * 0.5)
    assert agent.record.outcome == "stood" and agent.successes == 1
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0, head=-0.05))
    s, u = agent.cell, agent.action
    agent.step(obs(0.5, 98.0, 6.0, 9.0, head=0.0, outcome=Outcome.FELL))
    # a fall: lying on, 3.0 (y_0 / h) tau_u with the head 5 cm below the foot at the start
    assert agent.q.q[s, u] == pytest.approx(0.1 * math.exp(-1.0) * 3.0 * (-0.05 / 0.70) * 0.5)


def test_held_upright_short_of_the_final_goal_is_no_stand_up():
    """The task rules' "stood" while a sub-goal short of the final goal drives (a crouch on the
    foot): the trial ends "short of the goal", no stand-up, learned from as the time limit (the
    SMDP upper level bootstraps from the posture it ended in, here Q = 0)."""
    p = robot(HRLParams(upper="smdp", upper_tau=0.5, qlambda=QLambdaParams(lam=0.0)))
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0))
    s, u = agent.cell, agent.action
    assert agent.goal_cell != agent.final_cell
    agent.step(obs(0.5, 98.0, 6.0, 9.0, head=0.05, outcome=Outcome.STOOD))
    assert agent.record.outcome == SHORT and agent.successes == 0
    # the option's height reward alone: 3.0 y/h over the step, nothing for standing on
    assert agent.q.q[s, u] == pytest.approx(0.1 * 3.0 * 0.05 / 0.70 * 0.5)


def _ac(alpha_l, **kw):
    net = INGnetParams(mu=(2.0,) * 2 + (0.5,) * 2)
    return ActorCritic(ActorCriticParams(u_max=U_MAX, alpha_a=0.0, alpha_l=alpha_l, **kw), net, net, 1)


def _option(ac, x, rng, score, sigma_s=0.3, steps=3):
    """One option driven from reset and scored; returns the exploration it drove with."""
    ac.reset(x, rng)
    for _ in range(steps):
        a = ac.act(x, rng, sigma_s)
        ac.update(x, a, -0.1, x)
    explore = ac._explore.copy()
    ac.end_option(score)
    return explore


def test_linear_term_learns_by_the_cross_entropy_method():
    ac = _ac(1.0, linear_sigma=0.3, linear_sigma_min=0.01, linear_population=4, linear_elite=2,
             linear_keep=0.25)
    x = np.array([0.5, -1.0, 2.0, 4.0])
    phi = np.array([0.5, -1.0, 0.2, 0.4, 1.0])               # rates x 0.1 s, then the constant
    assert np.allclose(ac.features(x), phi)
    rng = np.random.default_rng(1)
    ac.reset(x, rng)
    a = ac.act(x, rng, sigma_s=0.01)
    # the option drives with L + s z, s = linear_sigma whatever sigma_s (> 0) is
    z = ac._explore / 0.3
    assert np.allclose(a.f, ac.actor.output(x) + (ac.linear + 0.3 * z) @ phi)
    ac.end_option(None)                                       # cut: teaches nothing
    scores = [0.5, -1.0, 2.0, 0.1]
    drawn = [_option(ac, x, rng, g) for g in scores[:3]]
    assert not ac.linear.any()                                # a generation is not complete
    drawn.append(_option(ac, x, rng, scores[3]))
    elite = np.array([drawn[2], drawn[0]])                    # the two best scores, 2.0 and 0.5
    assert np.allclose(ac.linear, 0.75 * elite.mean(axis=0), rtol=1e-12, atol=0.0)
    assert np.allclose(ac.linear_spread, np.maximum(0.25 * 0.3 + 0.75 * elite.std(axis=0), 0.01))
    # frozen (sigma_s 0): the bare controller is L itself, and an unexplored option credits nothing
    before, spread = ac.linear.copy(), ac.linear_spread.copy()
    ac.reset(x, rng)
    a = ac.act(x, rng, sigma_s=0.0)
    assert np.allclose(a.f, ac.output(x))
    for _ in range(4):
        _option(ac, x, rng, 5.0, sigma_s=0.0)
    # nor does an option the caller drives with the term unexplored
    for _ in range(4):
        ac.reset(x, rng)
        ac.act(x, rng, sigma_s=0.3, learn_linear=False)
        assert not ac._explore.any()
        ac.end_option(5.0)
    assert np.array_equal(ac.linear, before) and np.array_equal(ac.linear_spread, spread)


def test_the_spread_keeps_its_floor_and_bad_settings_are_refused():
    ac = _ac(1.0, linear_sigma=0.2, linear_sigma_min=0.15, linear_population=2, linear_elite=1,
             linear_keep=0.0)
    x = np.zeros(4)
    rng = np.random.default_rng(4)
    best = _option(ac, x, rng, 1.0)
    _option(ac, x, rng, 0.0)
    assert np.allclose(ac.linear, best)                       # keep 0: the elite's mean
    assert np.allclose(ac.linear_spread, 0.15)                # one elite has no spread: the floor
    with pytest.raises(ValueError, match="linear_elite"):
        ActorCriticParams(linear_population=2, linear_elite=3)
    with pytest.raises(ValueError, match="linear_keep"):
        ActorCriticParams(linear_keep=1.0)


def test_no_linear_rate_keeps_chapter_3s_actor():
    ac = _ac(0.0)
    x = np.array([0.3, 0.1, -0.2, 0.5])
    rng = np.random.default_rng(2)
    ac.reset(x, rng)
    a = ac.act(x, rng, 0.5)
    ac.update(x, a, -0.2, x)
    assert not ac.linear.any()


def test_linear_term_survives_a_weight_round_trip():
    p = robot(HRLParams(actor_critic=ActorCriticParams(u_max=U_MAX, alpha_l=0.05)))
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0))
    agent.step(obs(0.01, 97.0, 2.0, 7.0, rates=(1.0, -2.0, 0.5)))
    agent.step(obs(0.02, 96.0, -2.0, 8.0, rates=(1.0, -2.0, 0.5)))
    agent.abort_trial()
    m = agent.current
    m.ac.linear[:] = np.arange(m.ac.linear.size).reshape(m.ac.linear.shape)
    m.ac.linear_spread[:] = 0.25
    meta, arrays = agent_state(agent)
    back = restore_agent(agent.params, meta, arrays)
    assert np.array_equal(back.modules[agent.goal_cell].ac.linear, m.ac.linear)
    assert np.array_equal(back.modules[agent.goal_cell].ac.linear_spread, m.ac.linear_spread)
    bad = dict(arrays, **{f"m{agent.goal_cell}_linear_spread": -np.ones(m.ac.linear.shape)})
    with pytest.raises(ValueError, match="spread"):
        restore_agent(agent.params, meta, bad)
    arrays[f"m{agent.goal_cell}_linear"] = np.zeros((3, 3))
    with pytest.raises(ValueError, match="linear term"):
        restore_agent(agent.params, meta, arrays)


def _at_final(p):
    """An agent whose current sub-goal is upright, one step before reaching it."""
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    agent.start_trial(obs(0.0, 20.0, -10.0, 5.0))
    while agent.goal_cell != agent.final_cell:
        agent = HierarchicalAgent(p, np.random.default_rng(agent.rng.integers(1 << 30)))
        agent.start_trial(obs(0.0, 20.0, -10.0, 5.0))
    agent.step(obs(0.01, 18.0, -9.0, 4.0))
    return agent


def test_the_final_option_learns_through_the_hold_and_a_fall_there_costs_it():
    p = robot(HRLParams(hold_learning=True))
    agent = _at_final(p)
    module = agent.current
    agent.step(obs(0.02, 3.0, -2.0, 1.0, head=0.68))           # within 10 deg of upright
    assert agent.t_final == pytest.approx(0.02)
    w = module.ac.critic.net.weights.copy()
    assert agent.step(obs(0.03, -5.0, 4.0, 1.0, head=0.68)) is not None
    assert not np.array_equal(module.ac.critic.net.weights, w)   # 4.42 toward upright, learnt
    w = module.ac.critic.net.weights.copy()
    assert agent.step(obs(0.04, -50.0, 4.0, 1.0, head=0.3, outcome=Outcome.FELL)) is None
    dw = module.ac.critic.net.weights - w
    assert dw.min() < 0.0                                        # the fall pulled V down


def test_without_hold_learning_the_hold_learns_nothing():
    agent = _at_final(robot(HRLParams()))
    module = agent.current
    agent.step(obs(0.02, 3.0, -2.0, 1.0, head=0.68))
    w = module.ac.critic.net.weights.copy()
    agent.step(obs(0.03, -5.0, 4.0, 1.0, head=0.68))
    agent.step(obs(0.04, -50.0, 4.0, 1.0, head=0.3, outcome=Outcome.FELL))
    assert np.array_equal(module.ac.critic.net.weights, w)


def test_bad_upper_level_is_refused():
    with pytest.raises(ValueError, match="upper"):
        HRLParams(upper="dqn")
    with pytest.raises(ValueError, match="upper_tau"):
        HRLParams(upper_tau=0.0)


ROUTE = robot(HRLParams(route_deg=((10.0, -140.0, 5.0), (0.0, 0.0, 0.0))))


def test_a_route_takes_its_postures_in_order_and_learns_no_upper_level():
    agent = HierarchicalAgent(ROUTE, np.random.default_rng(0))
    cmd = agent.start_trial(obs(0.0, 98.0, 6.0, 9.0))
    assert agent.goal_cell == 0 and (cmd.hip_goal, cmd.knee_goal) == pytest.approx((-140 * D, 5 * D))
    agent.step(obs(0.01, 60.0, -80.0, 20.0))
    assert agent.goal_cell == 0
    cmd = agent.step(obs(0.02, 12.0, -136.0, 4.0, head=0.1))       # within 10 deg of the fold
    assert agent.goal_cell == agent.final_cell == 1 and (cmd.hip_goal, cmd.knee_goal) == (0.0, 0.0)
    assert agent.q.q.shape == (3, 1) and not agent.q.q.any()
    agent.step(obs(0.03, 2.0, -3.0, 1.0, head=0.68, outcome=Outcome.STOOD))
    assert agent.record.outcome == "stood" and agent.record.path == [(10.0, -140.0, 5.0), (0.0, 0.0, 0.0)]
    assert not agent.q.q.any() and sorted(agent.modules) == [0, 1]


def test_the_final_option_is_scored_by_its_return_as_the_upper_level_sees_it():
    p = dataclasses.replace(ROUTE, actor_critic=ActorCriticParams(u_max=U_MAX, alpha_l=1.0, linear_inputs="pitch"),
                            hold_learning=True)
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0, head=-0.05))
    first = agent.current
    agent.step(obs(0.01, 60.0, -80.0, 20.0, head=0.0))
    assert not first.ac._explore.any()                           # linear_modules "final": unexplored
    agent.step(obs(0.02, 12.0, -136.0, 4.0, head=0.1))           # the fold: the final option starts
    final = agent.current
    assert final is not first
    agent.step(obs(0.03, 5.0, -3.0, 1.0, head=0.6))
    assert final.ac._explore.any()
    agent.step(obs(0.04, 2.0, -3.0, 1.0, head=0.68, outcome=Outcome.STOOD))
    # r_X^o since the option started (t = 0.02) plus standing on, 3.0 tau_u, discounted (4.35)
    r = sum(math.exp(-(t - 0.02)) * 3.0 * y / 0.70 * 0.01 for t, y in ((0.02, 0.6), (0.03, 0.68)))
    expected = r + math.exp(-0.02) * 3.0
    assert [g for _, g in final.ac._population] == [pytest.approx(expected)]
    assert first.ac._population == []
    # a trial cut by the time limit scores nothing
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0, head=-0.05))
    agent.step(obs(0.02, 12.0, -136.0, 4.0, head=0.1))
    agent.step(obs(100.0, 2.0, -3.0, 1.0, head=0.68))
    assert agent.record.outcome == "time limit" and len(final.ac._population) == 1


def test_a_route_must_end_upright_and_match_the_robot():
    with pytest.raises(ValueError, match="upright"):
        HRLParams(route_deg=((10.0, -140.0, 5.0),))
    with pytest.raises(ValueError, match="3 angles"):
        HRLParams(route_deg=((10.0, -140.0), (0.0, 0.0, 0.0)))


def test_pitch_inputs_give_the_linear_term_the_pitch_alone():
    net = INGnetParams(mu=(2.0,) * 3 + (0.5,) * 3)
    ac = ActorCritic(ActorCriticParams(u_max=U_MAX, alpha_l=0.1, linear_inputs="pitch"), net, net, 2)
    x = np.array([0.3, -1.0, 0.2, 2.0, -5.0, 1.0])
    assert ac.linear.shape == (2, 3) and np.allclose(ac.features(x), (0.3, 0.2, 1.0))
    with pytest.raises(ValueError, match="linear_inputs"):
        ActorCriticParams(linear_inputs="joints")


def test_route_weights_round_trip_through_a_file(tmp_path):
    from standup.learning.weights import load_weights, save_weights

    agent = HierarchicalAgent(ROUTE, np.random.default_rng(0))
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0))
    agent.abort_trial()
    save_weights(tmp_path / "w.npz", agent, "fp")
    back, _ = load_weights(tmp_path / "w.npz", "fp", ROUTE)
    assert back.params == ROUTE and back.route is not None and back.final_cell == 1


def test_a_frozen_agent_drives_with_the_linear_term_unexplored():
    p = dataclasses.replace(ROUTE, actor_critic=ActorCriticParams(u_max=U_MAX, alpha_l=1.0, linear_inputs="pitch"),
                            hold_learning=True)
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    agent.module(1).ac.linear[:] = 0.2
    agent.frozen = True
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0))
    cmd = agent.step(obs(0.02, 12.0, -136.0, 4.0, head=0.1))     # the final option, sigma_0 = 0.01 > 0
    final = agent.current
    assert agent.goal_cell == 1 and not final.ac._explore.any()
    x = agent.lower_state(obs(0.02, 12.0, -136.0, 4.0, head=0.1))
    # the bare L, plus the schedule's own action noise sigma_0 n of at most a few hundredths
    assert cmd.hip_feedback == pytest.approx(float(final.ac.output(x)[0]), abs=0.05)


LINEAR_ALL = ActorCriticParams(u_max=U_MAX, alpha_l=1.0, linear_inputs="all")


def test_the_pd_init_makes_the_servo_and_the_term_that_pd():
    """linear_pd_deg: at the start each module's servo (3.18) plus its linear term is the PD of
    the given gains toward the module's sub-goal, for any state."""
    from standup.learning.rewards import SERVO_B, SERVO_K, servo_joint_torque

    p = dataclasses.replace(ROUTE, actor_critic=LINEAR_ALL, linear_pd_deg=(1.05, 0.052))
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    m = agent.module(0)
    rng = np.random.default_rng(4)
    k, b = 1.05 / D, 0.052 / D                                          # N m/rad, N m s/rad
    for x in rng.normal(0.0, [1.0, 1.5, 0.5, 3.0, 5.0, 5.0], (50, 6)):
        f = m.ac.output(x)
        for j, joint in enumerate((1, 2)):
            goal = m.goal[joint]
            got = servo_joint_torque(goal, x[joint], x[3 + joint], float(f[j]), SERVO_K, SERVO_B, U_MAX)
            want = U_MAX * (2 / math.pi) * math.atan(math.pi / 2 * (k * (goal - x[joint]) - b * x[3 + joint]) / U_MAX)
            assert got == pytest.approx(want, rel=1e-9, abs=1e-9)
    with pytest.raises(ValueError, match="linear_inputs"):
        dataclasses.replace(ROUTE, actor_critic=dataclasses.replace(LINEAR_ALL, linear_inputs="pitch"),
                            linear_pd_deg=(1.05, 0.052))                  # the pitch features have no joints
    with pytest.raises(ValueError, match="linear_pd_deg"):
        dataclasses.replace(ROUTE, actor_critic=LINEAR_ALL, linear_pd_deg=(-1.0, 0.0))


def test_the_lower_score_ranks_an_option_by_its_own_reward_even_when_cut():
    """linear_score "lower": an option cut by the time limit is scored by 4.42's discounted
    return with its last rate continued (under "upper" it is not scored at all); an achieved one
    by that return and 4.43 (standing still before the first stand-up)."""
    p = dataclasses.replace(ROUTE, actor_critic=LINEAR_ALL, linear_modules="all", linear_score="lower")
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0))
    first = agent.current
    s, tau = 30.0 * D, 0.5
    goal = np.array((10.0, -140.0, 5.0))
    expected, r = 0.0, 0.0
    for i, pose in enumerate(((60.0, -80.0, 20.0), (40.0, -100.0, 10.0))):
        agent.step(obs(0.01 * (i + 1), *pose))
        r = math.exp(-(np.linalg.norm(np.array(pose) - goal) * D) ** 2 / s ** 2) - 1.0
        expected += math.exp(-0.01 * i / tau) * r * 0.01
    agent.step(obs(100.0, 40.0, -100.0, 10.0))                         # the time limit
    assert agent.record.outcome == "time limit"
    tail = math.exp(-100.0 / tau) * tau * r                          # the last rate for ever, from the cut
    assert [g for _, g in first.ac._population] == [pytest.approx(expected + tail)]
    # achieved at 0.02 s with the rates (0.5, -1, 0.2) rad/s: 4.43 toward standing still
    agent.start_trial(obs(0.0, 98.0, 6.0, 9.0))
    agent.step(obs(0.01, 60.0, -80.0, 20.0))
    agent.step(obs(0.02, 12.0, -136.0, 4.0, rates=(0.5, -1.0, 0.2)))
    r1 = math.exp(-(np.linalg.norm(np.array((60.0, -80.0, 20.0)) - goal) * D) ** 2 / s ** 2) - 1.0
    r2 = math.exp(-(np.linalg.norm(np.array((12.0, -136.0, 4.0)) - goal) * D) ** 2 / s ** 2) - 1.0
    still = math.exp(-(0.25 + 1.0 + 0.04) / (60.0 * D) ** 2)
    want = r1 * 0.01 + math.exp(-0.01 / tau) * r2 * 0.01 + math.exp(-0.02 / tau) * still
    assert first.ac._population[-1][1] == pytest.approx(want)


def test_failing_exploration_explores_the_options_whose_term_fails():
    """linear_explore "failing": a module explores as often as its unexplored term failed
    (between 0.1 and 0.75), and what it has seen goes through a weights round trip."""
    p = dataclasses.replace(ROUTE, actor_critic=LINEAR_ALL, linear_modules="all", linear_explore="failing")
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    m = agent.module(0)
    assert m.explore_chance() == 0.75                                  # unjudged
    m.mean_tries.extend([True] * 10)
    assert m.explore_chance() == pytest.approx(0.1)
    m.mean_tries.extend([False] * 4)
    assert m.explore_chance() == pytest.approx(0.4)
    explored = 0
    for _ in range(400):
        agent.start_trial(obs(0.0, 98.0, 6.0, 9.0))
        explored += agent._explore_option
        tries = list(agent.current.mean_tries)
        agent.step(obs(0.01, 60.0, -80.0, 20.0))
        agent.step(obs(100.0, 60.0, -80.0, 20.0))                      # cut: the option failed
        if not agent._explore_option:
            assert list(agent.current.mean_tries) == (tries + [False])[-10:]
    assert 0.6 * 400 < explored < 0.9 * 400                           # failing: 0.75 of the options
    back = restore_agent(p, *agent_state(agent))
    assert list(back.module(0).mean_tries) == list(agent.module(0).mean_tries)
    with pytest.raises(ValueError, match="linear_explore"):
        dataclasses.replace(ROUTE, linear_explore="sometimes")


def test_the_final_option_keeps_a_spread_of_its_own(tmp_path):
    """final_linear_sigma: the final goal's module explores its linear term from its own start
    spread and keeps its own floor, the others the agent's; through a CEM step, new learning
    parameters (sec. 3.4's transfer) and a weights round trip. (0, 0) keeps every file as before."""
    from standup.learning.hierarchy import with_learning_params
    from standup.learning.weights import load_weights, params_to_dict, save_weights

    base = dataclasses.replace(ROUTE, actor_critic=LINEAR_ALL, linear_modules="all")
    assert "final_linear_sigma" not in params_to_dict(base)          # old files' fingerprints unchanged
    p = dataclasses.replace(base, final_linear_sigma=(0.5, 0.15))
    agent = HierarchicalAgent(p, np.random.default_rng(0))
    first, final = agent.module(0), agent.module(agent.final_cell)
    assert np.all(first.ac.linear_spread == LINEAR_ALL.linear_sigma)
    assert np.all(final.ac.linear_spread == 0.5)
    # generations of equal draws collapse the elite's spread: each module falls to its own floor
    for m in (first, final):
        equal_generations(m.ac, agent.rng, 20)
    assert np.allclose(first.ac.linear_spread, LINEAR_ALL.linear_sigma_min)
    assert np.allclose(final.ac.linear_spread, 0.15)
    with_learning_params(agent, dataclasses.replace(LINEAR_ALL, alpha_a=0.05))
    assert (final.ac.params.linear_sigma_min, final.ac.params.alpha_a) == (0.15, 0.05)
    assert first.ac.params.linear_sigma_min == LINEAR_ALL.linear_sigma_min
    save_weights(tmp_path / "w.npz", agent, "fp")
    for back in (restore_agent(agent.params, *agent_state(agent)), load_weights(tmp_path / "w.npz", "fp", agent.params)[0]):
        assert back.params.final_linear_sigma == (0.5, 0.15)
        fin = back.module(back.final_cell)
        assert fin.ac.params.linear_sigma_min == 0.15 and np.allclose(fin.ac.linear_spread, 0.15)
        assert back.module(0).ac.params.linear_sigma_min == LINEAR_ALL.linear_sigma_min
    for bad in ((0.0, 0.1), (0.5, -0.1), (0.1, 0.5), (0.5,)):
        with pytest.raises(ValueError, match="final_linear_sigma"):
            dataclasses.replace(base, final_linear_sigma=bad)
