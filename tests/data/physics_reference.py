"""Reference trajectory of the simulated robot: the lying start, a servo stand-up attempt
(hip -143 deg, knee 5 deg for 0.6 s, then upright), then the hip driven into its stop."""
import json
import math
import sys

from standup.sim_bus.robot import SERVO_B, SERVO_K, SimRobot

r = SimRobot(seed=0)
ph = r.physics
out = []
for k in range(2500):
    q, v = ph.q, ph.v
    if k < 600:
        gh, gk = math.radians(-143), math.radians(5)
    elif k < 1800:
        gh, gk = 0.0, 0.0
    else:
        gh, gk = None, None
    if gh is None:
        th, tk = 24.0, 0.0
    else:
        th = SERVO_K * (gh - q[4]) - SERVO_B * v[4]
        tk = SERVO_K * (gk - q[3]) - SERVO_B * v[3]
    r.step(th, tk)
    if k % 50 == 49:
        out.append([round(ph.t, 6), *ph.q, *ph.v])
json.dump({"source": "sim_bus.physics at 1a62b03 (Python step around pinocchio.aba)", "rows": out}, sys.stdout)
