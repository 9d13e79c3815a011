"""The robot's physics in MuJoCo: a second engine behind the same simulated robot.

`sim_bus.physics.Physics` integrates the project's own model (penalty contact, compiled step).
A stand-up that only works in that one contact law would not survive a real floor, so the
simulated robot can also run on MuJoCo, whose rigid-body solver and soft-constraint contact
nobody here wrote (`physics = "mujoco"` in sim.toml; `pip install -e '.[mujoco]'`).

One source of truth: the MuJoCo model is generated at start from config/robot.urdf, read by
MuJoCo's own URDF importer (links, masses, inertias, joint axes, the contact frames), plus what
robot.toml says beyond the URDF (joint friction, torque limit, gravity, the friction
coefficient). Added here: the planar base (slide x, slide z, hinge about +y on link3, so
qpos = [x, z, pitch, knee, hip] as in `Physics`), a floor plane, and one small sphere at each
contact frame that collides with the floor only.

What is MuJoCo's own: its contact (soft constraints with `solref` = (timeconst, dampratio) and
its default `solimp`, friction cone, `[mujoco]` in sim.toml), its joint limits (constraints at
the URDF's +-150 deg instead of the penalty stop), dry joint friction as `frictionloss` instead
of the smoothed tanh, and its integrator. robot.toml's contact spring constants are the
project's model only and are not used here.

The class keeps `Physics`' model and bookkeeping (kinematics, centre of mass, theta_m, energy
from Pinocchio) and replaces the state's integration: after each `mj_step` the MuJoCo state is
copied into the same arrays, so everything downstream (sensors, nodes, task rules) reads one
interface and the daemon cannot tell which engine it drives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from standup.config.loader import bounded, choice
from standup.model.robot import LINKS
from standup.sim_bus.config import RobotConfig
from standup.sim_bus.physics import Physics

mujoco = None      # imported by _require(): an optional extra, and slow to import


@dataclass(frozen=True)
class MujocoConfig:
    """MuJoCo's own contact and integration settings (`[mujoco]` in sim.toml; all optional).

    timeconst (s) and dampratio: the contact's `solref`, the time constant and damping ratio
    of the soft constraint's reference spring (MuJoCo advises timeconst >= 2 timesteps; 5 ms
    and 1.0 give a contact about as stiff as robot.toml's 5e4 N/m spring under this robot's
    weight). radius (m): the contact spheres at the URDF's contact frames. integrator: MuJoCo's
    "Euler" (semi-implicit, implicit joint damping, its default) or "implicitfast".
    cone: "pyramidal" (MuJoCo's default) or "elliptic" friction cone."""

    timeconst: float = bounded(0.0005, 0.1, default=0.005)
    dampratio: float = bounded(0.1, 10.0, default=1.0)
    radius: float = bounded(1e-4, 0.05, default=0.002)
    integrator: str = choice("Euler", "implicitfast", default="Euler")
    cone: str = choice("pyramidal", "elliptic", default="pyramidal")


def build_model(cfg: RobotConfig, mj: MujocoConfig) -> "mujoco.MjModel":
    """The MuJoCo model of the robot in `cfg` (its URDF and robot.toml), unscaled masses."""
    _require()
    assert cfg.model is not None, "load the config with load_robot_config()"
    spec = mujoco.MjSpec.from_file(str(cfg.model.path))
    spec.option.timestep = cfg.physics.dt / cfg.physics.substeps
    spec.option.gravity = [0.0, 0.0, -cfg.physics.gravity]
    spec.option.integrator = getattr(mujoco.mjtIntegrator, "mjINT_" + mj.integrator.upper())
    spec.option.cone = getattr(mujoco.mjtCone, "mjCONE_" + mj.cone.upper())
    bodies = {b.name: b for b in spec.bodies}
    for name in ("link3", "link2", "link1", *cfg.contact.points):
        if name not in bodies:
            raise ValueError(f"{cfg.model.path}: MuJoCo's URDF import has no body {name!r}")
    base = bodies["link3"]
    for jname, jtype, axis in (("x", mujoco.mjtJoint.mjJNT_SLIDE, [1, 0, 0]),
                               ("z", mujoco.mjtJoint.mjJNT_SLIDE, [0, 0, 1]),
                               ("pitch", mujoco.mjtJoint.mjJNT_HINGE, [0, 1, 0])):
        base.add_joint(name=jname, type=jtype, axis=axis)
    floor = spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[10, 10, 0.1])
    floor.contype, floor.conaffinity = 0, 1
    for g in (g for b in spec.bodies for g in b.geoms if g is not floor):
        g.contype = g.conaffinity = 0          # imported shapes: drawn, never colliding
    for point in cfg.contact.points:
        # On the frame's own body: the compiler fuses it into its link, at the frame's place.
        s = bodies[point].add_geom(name=point, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[mj.radius, 0, 0])
        s.contype, s.conaffinity, s.mass = 1, 0, 0.0
        s.friction = [cfg.contact.friction, 0.0, 0.0]
        s.solref = [mj.timeconst, mj.dampratio]
    model = spec.compile()
    if (model.nq, model.nv) != (5, 5):
        raise ValueError(f"{cfg.model.path}: expected a 5-dof planar model in MuJoCo, got nq={model.nq}")
    return model


def _require() -> None:
    global mujoco
    if mujoco is None:
        try:
            import mujoco as module
        except ImportError:
            raise RuntimeError("physics = \"mujoco\" needs the mujoco package: "
                               "pip install -e '.[mujoco]'") from None
        mujoco = module


class MujocoPhysics(Physics):
    """The robot's dynamics integrated by MuJoCo. Same interface and state as `Physics`."""

    def __init__(self, cfg: RobotConfig, mj: MujocoConfig = MujocoConfig()) -> None:
        _require()
        self.mj = mj
        self.mj_model = build_model(cfg, mj)
        self.mj_data = mujoco.MjData(self.mj_model)
        m = self.mj_model
        self._mj_body = {name: m.body(name).id for name in LINKS}
        self._mj_mass0 = {name: float(m.body_mass[i]) for name, i in self._mj_body.items()}
        self._mj_inertia0 = {name: m.body_inertia[i].copy() for name, i in self._mj_body.items()}
        self._mj_dof = {"knee": m.joint("knee").dofadr[0], "hip": m.joint("hip").dofadr[0]}
        self._mj_floor = m.geom("floor").id
        self._mj_geom = {m.geom(n).id: i for i, n in enumerate(cfg.contact.points)}
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._force = np.zeros(6)
        self._contacts_stale = True
        super().__init__(cfg)         # checks the model, then set_params() fills both engines

    # Contacts are read back from MuJoCo when asked for, not every step: the sensors and the
    # nodes never need them, and reading them costs more than the step itself.
    @property
    def contacts(self) -> dict:
        if self._contacts_stale:
            self._read_contacts()
        return self._contacts

    @contacts.setter
    def contacts(self, value: dict) -> None:
        self._contacts = value

    def touching(self) -> tuple[bool, bool, bool, bool]:
        if self._contacts_stale:
            self._read_contacts()
        return super().touching()

    # ----------------------------------------------------------------- parameters
    _NOT_MODELLED = ("normal_stiffness", "normal_damping", "tangential_stiffness", "tangential_damping")

    def set_params(self, **changes: object) -> None:
        """As `Physics.set_params`; the penalty contact's spring constants are not MuJoCo's
        (its contact is `[mujoco]` timeconst and dampratio) and are refused."""
        if hasattr(self, "params"):
            bad = [k for k in changes if k in self._NOT_MODELLED]
            if bad:
                raise ValueError(f"{', '.join(bad)}: not a parameter of MuJoCo's contact "
                                 f"(set [mujoco] timeconst and dampratio in sim.toml)")
        super().set_params(**changes)
        p, m = self.params, self.mj_model
        for name, i in self._mj_body.items():
            ratio = p.masses[name] / self._mass0[name]
            m.body_mass[i] = self._mj_mass0[name] * ratio
            m.body_inertia[i] = self._mj_inertia0[name] * ratio
        for joint, dof in self._mj_dof.items():
            m.dof_damping[dof] = p.viscous[joint]
            m.dof_frictionloss[dof] = p.coulomb[joint]
        for name in self.contact_names:
            m.geom_friction[m.geom(name).id, 0] = p.friction
        m.opt.gravity[:] = (0.0, 0.0, -p.gravity)
        contact_flag = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        if p.contact_enabled:
            m.opt.disableflags &= ~contact_flag
        else:
            m.opt.disableflags |= contact_flag
        mujoco.mj_setConst(m, self.mj_data)

    # ----------------------------------------------------------------- state
    def set_state(self, q: list[float], v: list[float] | None = None) -> None:
        super().set_state(q, v)
        d = self.mj_data
        mujoco.mj_resetData(self.mj_model, d)
        d.qpos[:] = self._state[:5]
        d.qvel[:] = self._state[5:]
        mujoco.mj_forward(self.mj_model, d)
        self._contacts_stale = True

    def save(self) -> tuple:
        """Everything the next steps depend on: MuJoCo's integration state (it holds the
        solver's warm start too) and the applied torques."""
        out = np.empty(mujoco.mj_stateSize(self.mj_model, self._state_spec))
        mujoco.mj_getState(self.mj_model, self.mj_data, out, self._state_spec)
        return (tuple(out.tolist()), self.t, self.tau_applied)

    def load(self, saved: tuple) -> None:
        state, self.t, self.tau_applied = saved
        d = self.mj_data
        mujoco.mj_setState(self.mj_model, d, np.array(state), self._state_spec)
        mujoco.mj_forward(self.mj_model, d)
        self._state[:5] = d.qpos
        self._state[5:] = d.qvel
        self._contacts_stale = True

    def accelerations(self, tau_hip: float, tau_knee: float) -> np.ndarray:
        """qdd (5,) MuJoCo computes at the current state for these joint torques (N m)."""
        d = self.mj_data
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[self._mj_dof["hip"]] = tau_hip
        d.qfrc_applied[self._mj_dof["knee"]] = tau_knee
        mujoco.mj_forward(self.mj_model, d)
        return d.qacc.copy()

    # ----------------------------------------------------------------- dynamics
    def step(self, tau_hip: float, tau_knee: float, w_hip: float = 0.0, w_knee: float = 0.0) -> None:
        """Advance one control period holding the joint torques (N m, saturated here) and the
        external torques w at the joints (N m, unsaturated: Physics.step)."""
        lim = self.params.torque_limit
        if not (math.isfinite(tau_hip) and math.isfinite(tau_knee)):
            tau_hip = tau_knee = 0.0
        tau_hip = float(min(lim, max(-lim, tau_hip)))
        tau_knee = float(min(lim, max(-lim, tau_knee)))
        self.tau_applied = (tau_hip, tau_knee)
        d = self.mj_data
        d.qfrc_applied[self._mj_dof["hip"]] = tau_hip + float(w_hip)
        d.qfrc_applied[self._mj_dof["knee"]] = tau_knee + float(w_knee)
        for _ in range(self.substeps):
            mujoco.mj_step(self.mj_model, d)
        self._state[:5] = d.qpos
        self._state[5:] = d.qvel
        self._contacts_stale = True
        self.t += self.dt

    def _read_contacts(self) -> None:
        """Which contact spheres touch the floor now, and their force (N, world x and z).
        From the contact list's arrays: walking its Python structs costs 20 us a contact."""
        self._contacts_stale = False
        rows = self._contact_rows
        rows[:] = 0.0
        d = self.mj_data
        if d.ncon == 0:
            return
        contacts = d.contact
        geoms, dist, frames = contacts.geom, contacts.dist, contacts.frame
        force = self._force
        for i in range(d.ncon):
            g1, g2 = int(geoms[i, 0]), int(geoms[i, 1])
            n = self._mj_geom.get(g2 if g1 == self._mj_floor else g1)
            if n is None or dist[i] > 0.0:
                continue
            mujoco.mj_contactForce(self.mj_model, d, i, force)
            # The frame's rows are the contact normal and tangents in world coordinates; the
            # force acts on geom2 along +normal (on geom1 the opposite).
            f = frames[i]
            fx = f[0] * force[0] + f[3] * force[1] + f[6] * force[2]
            fz = f[2] * force[0] + f[5] * force[1] + f[8] * force[2]
            sign = 1.0 if g1 == self._mj_floor else -1.0
            rows[n, 0] = 1.0
            rows[n, 2] += sign * fx
            rows[n, 3] += sign * fz
