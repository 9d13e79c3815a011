"""The robot's constants as the learners get them from whoever builds them
(learning.hierarchy.for_robot): the bundled robot model's L and u_max."""

from standup.learning.hierarchy import for_robot
from standup.model.robot import load_robot_model

_ROBOT = load_robot_model()
L = _ROBOT.total_length          # m, L of eq. 3.10 (0.7)
U_MAX = _ROBOT.torque_limit      # N m, u_max of sec. 3.2.3 (24)


def robot(params):
    """HRLParams or PlainParams with the bundled robot's L and u_max."""
    return for_robot(params, L, U_MAX)
