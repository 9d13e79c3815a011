"""The PD servo's stand-up as a teacher (sim_bus.teacher), and a teacher seeding a new agent's
upper level (`[imitation]` in train.toml)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from standup.config import default_path
from standup.config.loader import ConfigError
from standup.daemon.training import train as traincmd
from standup.learning import imitation
from standup.sim_bus.learning_env import SimLearningEnv
from standup.sim_bus.teacher import pd_stand_up


def test_pd_stand_up_is_a_teacher_from_lying_to_upright():
    teacher = pd_stand_up(SimLearningEnv(seed=0))
    assert teacher.stood
    assert math.degrees(teacher.theta_m[0]) > 90.0 and abs(math.degrees(teacher.theta_m[-1])) < 10.0
    assert teacher.head_height[-1] > 0.6 and teacher.dt == pytest.approx(0.01)


def test_a_sequence_that_does_not_stand_is_a_teacher_that_did_not_stand():
    teacher = pd_stand_up(SimLearningEnv(seed=0), sequence_deg=((-40.0, 0.0), (0.0, 0.0)), final_s=1.0)
    assert not teacher.stood


def test_the_shipped_teacher_seeds_the_upper_level_along_its_route():
    cfg = traincmd.load_train_config(default_path("train-ch4.toml"))[0]
    plain = traincmd.new_agent(cfg, 0, default_path("train.toml").parent)
    assert not plain.q.q.any()
    cfg = dataclasses.replace(cfg, imitation=traincmd.ImitationConfig(teacher="teacher-pd.csv"))
    agent = traincmd.new_agent(cfg, 0, default_path("train.toml").parent)
    teacher = imitation.load_teacher(default_path("teacher-pd.csv"))
    start = agent.grid.cell(teacher.posture(0))
    seeded = np.flatnonzero(agent.q.q[start])
    assert seeded.size == 1 and agent.q.q[start, seeded[0]] > 0.0
    # following the seeded moves from the start leads upright
    cell, steps = start, 0
    while cell != agent.final_cell and steps < 20:
        cell = agent.grid.next_cell(cell, int(agent.q.q[cell].argmax()))
        steps += 1
    assert cell == agent.final_cell
    with pytest.raises(imitation.TeacherError, match="nope.csv"):
        traincmd.new_agent(dataclasses.replace(cfg, imitation=traincmd.ImitationConfig(teacher="nope.csv")), 0,
                           default_path("train.toml").parent)


def test_a_route_config_takes_its_sub_goals_from_the_teachers_via_points(tmp_path):
    cfg = traincmd.load_train_config(default_path("train-route.toml"))[0]
    teacher = imitation.load_teacher(default_path("teacher-pd.csv"))
    assert cfg.agent.route_deg == imitation.route(teacher, 1)
    agent = traincmd.new_agent(cfg, 0, default_path("train.toml").parent)
    assert agent.route is not None and not agent.q.q.any()        # "route": no Q seeded
    # a teacher that cannot be read stops the load naming the file and the key
    text = default_path("train-route.toml").read_text().replace('teacher = "teacher-pd.csv"', 'teacher = "nope.csv"')
    (tmp_path / "train.toml").write_text(text)
    with pytest.raises(ConfigError, match=r"train.toml: imitation.teacher: .*nope.csv"):
        traincmd.load_train_config(tmp_path / "train.toml")


def test_a_learned_controllers_stand_up_is_a_teacher_and_the_agent_is_given_back_unfrozen():
    """agent_stand_up: the bundled controller's frozen trial, recorded as the learner sees it;
    each try counts as one of the agent's trials, and its frozen flag is restored."""
    from standup.learning.weights import load_weights, read_weights
    from standup.sim_bus.teacher import agent_stand_up

    path = default_path("demo-weights.npz")
    agent = load_weights(path, read_weights(path)[0]["robot_fingerprint"])[0]
    trials, env = agent.trials, SimLearningEnv(seed=0)
    taught = [agent_stand_up(env, agent) for _ in range(5)]          # frozen, it stands 4 in 5 here
    teacher = next(t for t in taught if t.stood)
    assert not agent.frozen and agent.trials == trials + 5
    assert math.degrees(teacher.theta_m[0]) > 90.0 and abs(math.degrees(teacher.theta_m[-1])) < 10.0
    assert teacher.head_height[-1] > 0.5 and teacher.dt == pytest.approx(0.01)


def test_the_grid_route_teacher_passes_the_grids_postures():
    """config/teacher-route-h.csv (E7h's): its 10-deg via-points' cells walk the grid from lying
    through theta_m = 30 and the crouch on the foot to upright."""
    teacher = imitation.load_teacher(default_path("teacher-route-h.csv"))
    cfg = traincmd.load_train_config(default_path("train-ch4-all.toml"))[0]
    grid = traincmd.new_agent(cfg, 0, default_path("train.toml").parent).grid
    cells = [tuple(round(math.degrees(v)) for v in grid.point(grid.cell(teacher.posture(i))))
             for i in imitation.via_points(teacher, 10.0)]
    assert teacher.stood and cells[-1] == (0, 0, 0)
    assert (30, -100, 0) in cells and (0, -150, 0) in cells
