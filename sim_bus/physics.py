"""Rigid-body physics of the planar robot with penalty ground contact.

Rigid-body dynamics: Pinocchio's articulated-body algorithm on the URDF with a planar floating
base (a composite joint PX + PZ + RY on link3, so q = v-coordinates: x, z, pitch, knee, hip).
Contact, joint friction, joint stops and the motor's saturation are generalised forces computed
in plain Python floats from the planar kinematics (DESIGN.md: tiny numpy operations cost about
1 us each, so a vectorised version of five contacts is several times slower).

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

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from standup.sim_bus.config import LINKS, RobotConfig

_BODY_INDEX = {name: i for i, name in enumerate(LINKS)}  # 0 link3, 1 link2, 2 link1


@dataclass
class PhysicalParams:
    """What may change at run time (robustness tests, the "real" robot of sec. 3.4, sec. 5.5)."""

    masses: dict[str, float]                 # kg per link
    viscous: dict[str, float]                # N m s/rad per joint ("hip", "knee")
    coulomb: dict[str, float]                # N m per joint
    normal_stiffness: float
    normal_damping: float
    tangential_stiffness: float
    tangential_damping: float
    friction: float
    contact_enabled: bool
    gravity: float
    torque_limit: float


@dataclass(slots=True)
class ContactState:
    """Per contact point: in contact now, the tangential anchor, and the last force (N, world)."""

    active: bool = False
    anchor: float = 0.0
    fx: float = 0.0
    fz: float = 0.0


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
        links = {lp.name: lp for lp in cfg.model.links}
        self.length = tuple(links[n].length for n in LINKS)
        self.com_offset = tuple(links[n].com for n in LINKS)
        self.sign_knee, self.sign_hip = cfg.model.joint_axis_sign
        self.limit_knee, self.limit_hip = cfg.model.joint_limit
        self.dt = cfg.physics.dt
        self.substeps = cfg.physics.substeps
        self.contact_names = cfg.contact.points
        # (body index, local x, local z) per contact point, in the link's own frame.
        self._contact_geom = [(_BODY_INDEX[cfg.model.frames[n][0]],) + cfg.model.frames[n][1:]
                              for n in self.contact_names]
        self.contacts = {n: ContactState() for n in self.contact_names}
        toe, heel = cfg.model.frames["toe"], cfg.model.frames["heel"]
        if toe[0] != "link3" or heel[0] != "link3":
            raise ValueError(f"{cfg.model.path}: toe and heel must be frames of link3")
        self._foot_centre = (0.5 * (toe[1] + heel[1]), 0.5 * (toe[2] + heel[2]))
        self._contact_loop = [(b, lx, lz, self.contacts[n]) for (b, lx, lz), n in zip(self._contact_geom, self.contact_names)]
        self.params = PhysicalParams(
            masses={n: m * getattr(cfg.mass_scale, n) for n, m in self._mass0.items()},
            viscous={"hip": cfg.joints.hip.viscous, "knee": cfg.joints.knee.viscous},
            coulomb={"hip": cfg.joints.hip.coulomb, "knee": cfg.joints.knee.coulomb},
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
        self.q = [0.0, 0.0, 0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0, 0.0, 0.0]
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
            if isinstance(getattr(p, key), dict):
                allowed = getattr(p, key).keys()
                bad = [k for k in value if k not in allowed]  # type: ignore[union-attr]
                if bad:
                    raise ValueError(f"{key}: unknown name(s) {bad} (expected {sorted(allowed)})")
                bad_v = [k for k, x in value.items() if not (math.isfinite(x) and x >= 0)]  # type: ignore[union-attr]
                if bad_v or (key == "masses" and any(x <= 0 for x in value.values())):  # type: ignore[union-attr]
                    raise ValueError(f"{key}: values must be finite and positive, got {value}")
            elif not isinstance(value, bool) and not (math.isfinite(float(value)) and float(value) >= 0):  # type: ignore[arg-type]
                raise ValueError(f"{key}: expected a finite non-negative value, got {value!r}")
        for key, value in changes.items():
            if isinstance(getattr(p, key), dict):
                getattr(p, key).update(value)  # type: ignore[arg-type]
            else:
                setattr(p, key, value)
        for name in LINKS:
            ratio = p.masses[name] / self._mass0[name]
            base = self._inertia0[name]
            self.model.inertias[self._jid[name]] = pin.Inertia(
                base.mass * ratio, base.lever.copy(), base.inertia * ratio)
        self.model.gravity.linear = np.array([0.0, 0.0, -p.gravity])
        self._mass = tuple(p.masses[n] for n in LINKS)
        self._total_mass = sum(self._mass)

    # ----------------------------------------------------------------- state
    def set_state(self, q: list[float], v: list[float] | None = None) -> None:
        """Set q = [x, z, pitch, knee, hip] and v (zero by default); contacts restart unanchored."""
        self.q = [float(a) for a in q]
        self.v = [float(a) for a in v] if v is not None else [0.0] * 5
        for c in self.contacts.values():
            c.active, c.fx, c.fz = False, 0.0, 0.0

    def _origins(self, q: list[float]) -> tuple[float, ...]:
        """Joint origins and absolute angles (rotation about +y) per body, in LINKS order:
        (x3, z3, phi3, x2, z2, phi2, x1, z1, phi1)."""
        x3, z3, phi3 = q[0], q[1], q[2]
        phi2 = phi3 + self.sign_knee * q[3]
        phi1 = phi2 + self.sign_hip * q[4]
        l3, l2, _ = self.length
        x2 = x3 + l3 * math.sin(phi3)
        z2 = z3 + l3 * math.cos(phi3)
        x1 = x2 + l2 * math.sin(phi2)
        z1 = z2 + l2 * math.cos(phi2)
        return x3, z3, phi3, x2, z2, phi2, x1, z1, phi1

    def points(self, names: tuple[str, ...] | None = None) -> Points:
        """World positions (m) of URDF frames: contact points by default."""
        o = self._origins(self.q)
        out = Points()
        frames = self.cfg.model.frames  # type: ignore[union-attr]
        for n in names or self.contact_names:
            body, lx, lz = _BODY_INDEX[frames[n][0]], frames[n][1], frames[n][2]
            ox, oz, phi = o[3 * body: 3 * body + 3]
            c, s = math.cos(phi), math.sin(phi)
            out.x[n] = ox + c * lx + s * lz
            out.z[n] = oz - s * lx + c * lz
        return out

    def com(self) -> tuple[float, float]:
        """Whole-body centre of mass (x, z) in m."""
        return self._com(self._origins(self.q))

    def _com(self, o: tuple[float, ...]) -> tuple[float, float]:
        mx = mz = 0.0
        for body in range(3):
            ox, oz, phi = o[3 * body: 3 * body + 3]
            c = self.com_offset[body]
            mx += self._mass[body] * (ox + c * math.sin(phi))
            mz += self._mass[body] * (oz + c * math.cos(phi))
        return mx / self._total_mass, mz / self._total_mass

    def theta_m(self) -> float:
        """Angle (rad) from the vertical of the line from the foot centre (midway between
        toe and heel) to the centre of mass: +pi/2 lying, 0 upright (Fig. 3.1)."""
        o = self._origins(self.q)
        cx, cz = self._com(o)
        x3, z3, phi3 = o[0], o[1], o[2]
        lx, lz = self._foot_centre
        fx = x3 + math.cos(phi3) * lx + math.sin(phi3) * lz
        fz = z3 - math.sin(phi3) * lx + math.cos(phi3) * lz
        return math.atan2(cx - fx, cz - fz)

    def energy(self) -> tuple[float, float]:
        """(kinetic, potential) energy in J, from Pinocchio (a check on the integration)."""
        q = np.array(self.q)
        v = np.array(self.v)
        ke = pin.computeKineticEnergy(self.model, self.data, q, v)
        pe = pin.computePotentialEnergy(self.model, self.data, q)
        return float(ke), float(pe)

    # ----------------------------------------------------------------- dynamics
    def step(self, tau_hip: float, tau_knee: float) -> None:
        """Advance one control period `dt` holding the joint torques (N m, saturated here)."""
        p = self.params
        lim = p.torque_limit
        if not (math.isfinite(tau_hip) and math.isfinite(tau_knee)):
            tau_hip = tau_knee = 0.0        # a motor refuses a command it cannot represent
        tau_hip = min(lim, max(-lim, tau_hip))
        tau_knee = min(lim, max(-lim, tau_knee))
        self.tau_applied = (tau_hip, tau_knee)
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            self._substep(tau_hip, tau_knee, h)
        self.t += self.dt

    def _substep(self, tau_hip: float, tau_knee: float, h: float) -> None:
        q, v, p = self.q, self.v, self.params
        x3, z3, phi3, x2, z2, phi2, x1, z1, phi1 = self._origins(q)
        w3 = v[2]
        w2 = w3 + self.sign_knee * v[3]
        w1 = w2 + self.sign_hip * v[4]
        gx = gz = g3 = gk = gh = 0.0
        if p.contact_enabled:
            k, d = p.normal_stiffness, p.normal_damping
            kt, dtg, mu = p.tangential_stiffness, p.tangential_damping, p.friction
            sk, sh = self.sign_knee, self.sign_hip
            for body, lx, lz, c in self._contact_loop:
                if body == 0:
                    ox, oz, phi = x3, z3, phi3
                elif body == 1:
                    ox, oz, phi = x2, z2, phi2
                else:
                    ox, oz, phi = x1, z1, phi1
                cs, sn = math.cos(phi), math.sin(phi)
                px = ox + cs * lx + sn * lz
                pz = oz - sn * lx + cs * lz
                if pz >= 0.0:
                    if c.active:
                        c.active, c.fx, c.fz = False, 0.0, 0.0
                    continue
                # Point velocity: base translation plus each rotation omega about +y at its
                # joint, omega x r = (omega r_z, -omega r_x).
                vx = v[0] + w3 * (pz - z3)
                vz = v[1] - w3 * (px - x3)
                if body >= 1:
                    vx += (w2 - w3) * (pz - z2)
                    vz -= (w2 - w3) * (px - x2)
                if body == 2:
                    vx += (w1 - w2) * (pz - z1)
                    vz -= (w1 - w2) * (px - x1)
                fz = -k * pz - d * vz
                if fz < 0.0:
                    fz = 0.0
                if not c.active:
                    c.active, c.anchor = True, px
                fx = -kt * (px - c.anchor) - dtg * vx
                fmax = mu * fz
                if fx > fmax:
                    fx = fmax
                    c.anchor = px + fmax / kt
                elif fx < -fmax:
                    fx = -fmax
                    c.anchor = px - fmax / kt
                c.fx, c.fz = fx, fz
                # Generalised forces J^T f, the same rotations as for the velocity.
                gx += fx
                gz += fz
                g3 += fx * (pz - z3) - fz * (px - x3)
                if body >= 1:
                    gk += sk * (fx * (pz - z2) - fz * (px - x2))
                if body == 2:
                    gh += sh * (fx * (pz - z1) - fz * (px - x1))
        gk += tau_knee + self._joint_passive(q[3], v[3], self.limit_knee, "knee")
        gh += tau_hip + self._joint_passive(q[4], v[4], self.limit_hip, "hip")
        a = pin.aba(self.model, self.data, np.array(q), np.array(v),
                    np.array((gx, gz, g3, gk, gh))).tolist()
        for i in range(5):
            v[i] += h * a[i]
            q[i] += h * v[i]

    def _joint_passive(self, angle: float, rate: float, limit: float, joint: str) -> float:
        """Viscous and (smoothed) Coulomb friction plus the mechanical stop, in N m."""
        p = self.params
        tau = -p.viscous[joint] * rate
        fc = p.coulomb[joint]
        if fc > 0.0:
            tau -= fc * math.tanh(rate / self.cfg.friction_model.coulomb_velocity)
        stops = self.cfg.joint_stops
        over = angle - limit if angle > limit else (angle + limit if angle < -limit else 0.0)
        if over != 0.0:
            push = -stops.stiffness * over - stops.damping * rate
            # A stop pushes back, never pulls the joint into the limit.
            tau += min(push, 0.0) if over > 0 else max(push, 0.0)
        return tau
