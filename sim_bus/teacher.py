"""Teachers for imitation (sec. 4.9, learning.imitation) made on the simulated robot.

`pd_stand_up` records the PD servo's own stand-up: the servo of eq. 3.18 alone (no learned
term) driven through a short sequence of joint goals, each held until the joints are within
`switch_deg` of it (or `hold_s` passes), the last until the task rules say the robot stood. The
teacher is the motion as the learner sees it (every learning step: estimated pitch and joint
angles, theta_m and head height from kinematics), cut where the robot has come to rest upright:
the first sample after which the posture stays within `rest_deg` of the last one.

`agent_stand_up` records a learned controller's trial instead (a recorded successful trial:
frozen, so nothing is learned; its action noise as its schedule has it at its trial count, and
the trial counts as one of its trials), cut the same way.
"""

from __future__ import annotations

import math

import numpy as np

from standup.learning.episode import Observation, ServoCommand
from standup.learning.hierarchy import HierarchicalAgent
from standup.learning.imitation import Teacher
from standup.learning.trainer import run_trial
from standup.sim_bus.learning_env import SimLearningEnv

D = math.pi / 180.0
#: The PD servo's stand-up on the nominal robot: the hip folded to -143 deg with the knee at 5,
#: then straight (found among random sequences by bench/feasibility.py).
PD_SEQUENCE_DEG = ((-143.0, 5.0), (0.0, 0.0))


def pd_stand_up(env: SimLearningEnv, sequence_deg=PD_SEQUENCE_DEG, switch_deg: float = 7.0,
                hold_s: float = 1.0, final_s: float = 4.0, rest_deg: float = 3.0) -> Teacher:
    """The PD servo's motion through `sequence_deg` ((hip, knee) goals, deg) from `env`'s lying
    start; `Teacher.stood` says whether it stood up."""
    o = env.reset()
    rows = [(o.t, *o.x[:3], o.theta_m, o.head_height)]
    outcome = None
    for i, (hip, knee) in enumerate(sequence_deg):
        last = i == len(sequence_deg) - 1
        t0 = o.t
        while o.t - t0 < (final_s if last else hold_s):
            o = env.advance(ServoCommand(hip * D, knee * D))
            if o.outcome is not None:      # the judge may end a learning step early: not kept
                outcome = o.outcome.value
                break
            rows.append((o.t, *o.x[:3], o.theta_m, o.head_height))
            if not last and abs(o.x[1] / D - hip) < switch_deg and abs(o.x[2] / D - knee) < switch_deg:
                break
        if outcome is not None:
            break
    return _teacher(rows, outcome == "stood", rest_deg)


def agent_stand_up(env: SimLearningEnv, agent: HierarchicalAgent, rest_deg: float = 3.0) -> Teacher:
    """One frozen trial of `agent` from `env`'s lying start; `Teacher.stood` says whether it
    stood up (the agent's own judgement: the task rules' stand-up with its final option driving)."""
    rows: list[tuple[float, ...]] = []

    def keep(o: Observation) -> None:
        if o.outcome is None:              # the judge may end a learning step early: not kept
            rows.append((o.t, *o.x[:3], o.theta_m, o.head_height))

    frozen, agent.frozen = agent.frozen, True
    try:
        record = run_trial(agent, env, keep)
    finally:
        agent.frozen = frozen
    return _teacher(rows, record.outcome == "stood", rest_deg)


def _teacher(rows: list[tuple[float, ...]], stood: bool, rest_deg: float) -> Teacher:
    """The samples (t, theta0, theta1, theta2, theta_m, head) as a Teacher, a stand-up cut where
    the posture has come to rest."""
    r = np.array(rows)
    posture = np.column_stack((r[:, 4], r[:, 2], r[:, 3]))
    if stood:
        far = np.flatnonzero(np.linalg.norm(posture - posture[-1], axis=1) > rest_deg * D)
        end = int(far[-1]) + 2 if far.size else len(r)
        r = r[:max(end, 6)]
    return Teacher(r[:, 0] - r[0, 0], r[:, 1:4].copy(), r[:, 4].copy(), r[:, 5].copy(), stood=stood)
