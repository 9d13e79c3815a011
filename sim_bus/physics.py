"""Rigid-body physics of the planar robot with penalty ground contact.

The model: Pinocchio builds it from the URDF with a planar floating base (a composite joint
PX + PZ + RY on link3, so q = v-coordinates: x, z, pitch, knee, hip) and holds the masses and
inertias (`set_params` scales them); kinematics, energy and the tests' references come from it.
The step itself (contact, joint friction, joint stops, the dynamics of that model and the
integration) is `sim_bus.planar.step`, compiled, since a step in Python floats around
Pinocchio's `aba` cost about 17 us, half of it in list-to-array conversions.

Contact model (stated in config/robot.toml, [contact]): at each contact point below the ground
z = 0, a normal spring-damper that never pulls, f_n = max(0, -k z - d zdot), and a tangential
spring-damper anchored where the point touched down, f_t = -k_t (x - x_a) - d_t xdot, limited to
|f_t| <= mu f_n; when the limit is hit the anchor slides so that the spring alone gives the
limit (stick-slip Coulomb friction). Integration: semi-implicit Euler with `substeps` steps per
control period.

Joint torques, friction and stops act on the joint coordinates theta1 (hip) and theta2 (knee)
as the URDF defines them (both axes along -y: see config/robot.urdf for why).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np
import pinocchio as pin

from standup.model.chain import BODY_INDEX, PlanarChain
from standup.model.robot import LINKS
from standup.sim_bus import planar
from standup.sim_bus.config import RobotConfig


@dataclass(frozen=True)
class PhysicalParams:
    """What may change at run time (robustness tests, the "real" robot of sec. 3.4, sec. 5.5).
    Read-only: change it with `Physics.set_params`, which also updates the compiled step's
    copy (a field written here directly would silently not reach the step)."""

    masses: Mapping[str, float]              # kg per link
    viscous: Mapping[str, float]             # N m s/rad per joint ("hip", "knee")
    coulomb: Mapping[str, float]             # N m per joint
    normal_stiffness: float
    normal_damping: float
    tangential_stiffness: float
    tangential_damping: float
    friction: float
    contact_enabled: bool
    gravity: float
    torque_limit: float


class ContactState:
    """Per contact point: in contact now, the tangential anchor (m, world x), and the last
    force (N, world); a view of the point's row in the compiled step's contact array."""

    __slots__ = ("_row",)

    def __init__(self, row: np.ndarray) -> None:
        self._row = row

    @property
    def active(self) -> bool:
        return bool(self._row[0] != 0.0)

    @active.setter
    def active(self, value: bool) -> None:
        self._row[0] = 1.0 if value else 0.0

    @property
    def anchor(self) -> float:
        return float(self._row[1])

    @anchor.setter
    def anchor(self, value: float) -> None:
        self._row[1] = value

    @property
    def fx(self) -> float:
        return float(self._row[2])

    @property
    def fz(self) -> float:
        return float(self._row[3])

    def release(self) -> None:
        """Out of contact: no force, the anchor forgotten at the next touch-down."""
        self._row[0] = self._row[2] = self._row[3] = 0.0


@dataclass
class Points:
    """World positions of named points (m), from `Physics.points()`."""

    x: dict[str, float] = field(default_factory=dict)
    z: dict[str, float] = field(default_factory=dict)


class Physics:
    """The robot's dynamics. State: `q` = [x, z, pitch, knee, hip], `v` its time derivative."""

    def __init__(self, cfg: RobotConfig) -> None:
        assert cfg.model is not None, "load the config with load_robot_config()"
        self.cfg = cfg
        root = pin.JointModelComposite()
        root.addJoint(pin.JointModelPX())
        root.addJoint(pin.JointModelPZ())
        root.addJoint(pin.JointModelRY())
        self.model = pin.buildModelFromUrdf(str(cfg.model.path), root)
        self.data = self.model.createData()
        if (self.model.nq, self.model.nv) != (5, 5):
            raise ValueError(f"{cfg.model.path}: expected a 5-dof planar model, got nq={self.model.nq}")
        self._jid = {name: self.model.frames[self.model.getFrameId(name)].parentJoint for name in LINKS}
        self._inertia0 = {name: self.model.inertias[self._jid[name]].copy() for name in LINKS}
        self._mass0 = {lp.name: lp.mass for lp in cfg.model.links}
        self.chain = PlanarChain(cfg.model)       # the bookkeeping's kinematics: the robot model's
        self.sign_knee, self.sign_hip = self.chain.sign_knee, self.chain.sign_hip
        self.limit_knee, self.limit_hip = cfg.model.joint_limit
        self.dt = cfg.physics.dt
        self.substeps = cfg.physics.substeps
        self.contact_names = cfg.contact.points
        # (body index, local x, local z) per contact point, in the link's own frame.
        self._contact_geom = [(BODY_INDEX[cfg.model.frames[n][0]],) + cfg.model.frames[n][1:]
                              for n in self.contact_names]
        self._geometry = np.array(self._contact_geom, dtype=np.float64)
        self._contact_rows = np.zeros((len(self.contact_names), 4))
        self.contacts = {n: ContactState(self._contact_rows[i]) for i, n in enumerate(self.contact_names)}
        # The task rules' parts; one not among the contact points never touches (index -1 is a
        # constant 0 appended in touching()).
        self._touch_index = [self.contact_names.index(n) if n in self.contact_names else -1
                             for n in ("toe", "heel", "knee_point", "hip_point", "head")]
        # State q then v, and the compiled step's body and parameter arrays (set_params fills).
        self._state = np.zeros(10)
        self._bodies = np.zeros((3, 6))
        self._params = np.zeros(len(planar.PARAM_NAMES))
        self.params = PhysicalParams(
            masses=MappingProxyType({n: m * getattr(cfg.mass_scale, n) for n, m in self._mass0.items()}),
            viscous=MappingProxyType({"hip": cfg.joints.hip.viscous, "knee": cfg.joints.knee.viscous}),
            coulomb=MappingProxyType({"hip": cfg.joints.hip.coulomb, "knee": cfg.joints.knee.coulomb}),
            normal_stiffness=cfg.contact.normal_stiffness,
            normal_damping=cfg.contact.normal_damping,
            tangential_stiffness=cfg.contact.tangential_stiffness,
            tangential_damping=cfg.contact.tangential_damping,
            friction=cfg.contact.friction,
            contact_enabled=cfg.contact.enabled,
            gravity=cfg.physics.gravity,
            torque_limit=cfg.torque_limit,
        )
        self.set_params()
        self.t = 0.0
        self.tau_applied = (0.0, 0.0)       # hip, knee after saturation (N m)

    # ----------------------------------------------------------------- parameters
    def set_params(self, **changes: object) -> None:
        """Change physical parameters at run time, e.g. `set_params(masses={"link1": 1.2},
        viscous={"hip": 3.0})`. A link's inertia scales with its mass (same radius of
        gyration). Unknown names raise ValueError and change nothing."""
        p = self.params
        for key, value in changes.items():
            if not hasattr(p, key):
                raise ValueError(f"unknown physical parameter {key!r}")
            if isinstance(getattr(p, key), Mapping):
                allowed = getattr(p, key).keys()
                bad = [k for k in value if k not in allowed]  # type: ignore[union-attr]
                if bad:
                    raise ValueError(f"{key}: unknown name(s) {bad} (expected {sorted(allowed)})")
                bad_v = [k for k, x in value.items() if not (math.isfinite(x) and x >= 0)]  # type: ignore[union-attr]
                if bad_v or (key == "masses" and any(x <= 0 for x in value.values())):  # type: ignore[union-attr]
                    raise ValueError(f"{key}: values must be finite and positive, got {value}")
            elif not isinstance(value, bool) and not (math.isfinite(float(value)) and float(value) >= 0):  # type: ignore[arg-type]
                raise ValueError(f"{key}: expected a finite non-negative value, got {value!r}")
        new: dict[str, object] = {}
        for key, value in changes.items():
            old = getattr(p, key)
            new[key] = MappingProxyType({**old, **value}) if isinstance(old, Mapping) else value  # type: ignore[dict-item]
        self.params = p = dataclasses.replace(p, **new)
        for name in LINKS:
            ratio = p.masses[name] / self._mass0[name]
            base = self._inertia0[name]
            self.model.inertias[self._jid[name]] = pin.Inertia(
                base.mass * ratio, base.lever.copy(), base.inertia * ratio)
        self.model.gravity.linear = np.array([0.0, 0.0, -p.gravity])
        self._mass = tuple(p.masses[n] for n in LINKS)
        for i, name in enumerate(LINKS):
            jid = self._jid[name]
            inertia = self.model.inertias[jid]
            joint = self.model.jointPlacements[jid].translation
            self._bodies[i] = (inertia.mass, inertia.lever[0], inertia.lever[2], inertia.inertia[1, 1],
                               joint[0], joint[2])
        stops = self.cfg.joint_stops
        values = {
            "normal_stiffness": p.normal_stiffness, "normal_damping": p.normal_damping,
            "tangential_stiffness": p.tangential_stiffness, "tangential_damping": p.tangential_damping,
            "friction": p.friction, "contact_enabled": 1.0 if p.contact_enabled else 0.0,
            "gravity": p.gravity, "viscous_knee": p.viscous["knee"], "viscous_hip": p.viscous["hip"],
            "coulomb_knee": p.coulomb["knee"], "coulomb_hip": p.coulomb["hip"],
            "coulomb_velocity": self.cfg.friction_model.coulomb_velocity,
            "stop_stiffness": stops.stiffness, "stop_damping": stops.damping,
            "limit_knee": self.limit_knee, "limit_hip": self.limit_hip,
            "sign_knee": self.sign_knee, "sign_hip": self.sign_hip,
        }
        self._params[:] = [values[n] for n in planar.PARAM_NAMES]

    # ----------------------------------------------------------------- state
    @property
    def q(self) -> tuple[float, ...]:
        """(x, z, pitch, knee, hip) in m and rad; read-only (set_state places the robot)."""
        return tuple(self._state[:5].tolist())

    @property
    def v(self) -> tuple[float, ...]:
        """The time derivative of q (m/s, rad/s); read-only."""
        return tuple(self._state[5:].tolist())

    def set_state(self, q: list[float], v: list[float] | None = None) -> None:
        """Set q = [x, z, pitch, knee, hip] and v (zero by default); contacts restart unanchored."""
        self._state[:5] = [float(a) for a in q]
        self._state[5:] = [float(a) for a in v] if v is not None else 0.0
        for c in self.contacts.values():
            c.release()

    def save(self) -> tuple:
        """Everything the next steps depend on (the state, time, contact anchors and the
        applied torques), for `load` on a physics of the same config and parameters."""
        return (tuple(self._state.tolist()), self.t, tuple(self._contact_rows.ravel().tolist()),
                self.tau_applied)

    def load(self, saved: tuple) -> None:
        """Continue exactly where `save` was taken."""
        state, self.t, rows, self.tau_applied = saved
        self._state[:] = state
        self._contact_rows[:] = np.reshape(rows, self._contact_rows.shape)

    def points(self, names: tuple[str, ...] | None = None) -> Points:
        """World positions (m) of URDF frames: contact points by default."""
        o = self.chain.origins(self.q)
        out = Points()
        for n in names or self.contact_names:
            out.x[n], out.z[n] = self.chain.point(o, n)
        return out

    def com(self) -> tuple[float, float]:
        """Whole-body centre of mass (x, z) in m."""
        return self.chain.com(self.chain.origins(self.q), self._mass)

    def theta_m(self) -> float:
        """Angle (rad) from the vertical of the line from the foot centre (midway between
        toe and heel) to the centre of mass: +pi/2 lying, 0 upright (Fig. 3.1)."""
        return self.chain.theta_m(self.q, self._mass)

    def touching(self) -> tuple[bool, bool, bool, bool]:
        """Which parts touch the ground now: (foot, knee, hip, head), as the task rules take
        them (the foot is the toe or the heel)."""
        active = self._contact_rows[:, 0].tolist()
        active.append(0.0)
        i = self._touch_index
        return (active[i[0]] != 0.0 or active[i[1]] != 0.0, active[i[2]] != 0.0,
                active[i[3]] != 0.0, active[i[4]] != 0.0)

    def energy(self) -> tuple[float, float]:
        """(kinetic, potential) energy in J, from Pinocchio (a check on the integration)."""
        q = np.array(self.q)
        v = np.array(self.v)
        ke = pin.computeKineticEnergy(self.model, self.data, q, v)
        pe = pin.computePotentialEnergy(self.model, self.data, q)
        return float(ke), float(pe)

    # ----------------------------------------------------------------- dynamics
    def step(self, tau_hip: float, tau_knee: float, w_hip: float = 0.0, w_knee: float = 0.0) -> None:
        """Advance one control period `dt` holding the joint torques (N m, saturated here) and
        the external torques w at the joints (N m, not the motors': unsaturated; sec. 5.5's
        disturbance, learning.robust_lower)."""
        p = self.params
        lim = p.torque_limit
        if not (math.isfinite(tau_hip) and math.isfinite(tau_knee)):
            tau_hip = tau_knee = 0.0        # a motor refuses a command it cannot represent
        # floats whatever came in (an int or numpy scalar would make numba compile another version)
        tau_hip = float(min(lim, max(-lim, tau_hip)))
        tau_knee = float(min(lim, max(-lim, tau_knee)))
        self.tau_applied = (tau_hip, tau_knee)
        planar.step(self._state, self._contact_rows, self._geometry, self._bodies, self._params,
                    tau_hip + float(w_hip), tau_knee + float(w_knee), self.dt / self.substeps, self.substeps)
        self.t += self.dt
