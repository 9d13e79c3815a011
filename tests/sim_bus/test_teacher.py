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
