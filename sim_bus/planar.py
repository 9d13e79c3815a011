"""The physics step compiled: planar rigid-body dynamics of the three-link chain with contact.

`Physics.step` spends its time here, 1000 times a simulated second. In Python floats with
Pinocchio's `aba` the step cost about 17 us, half of it converting five-element lists to arrays
and back for one 3 us call; compiled with numba the whole step (contacts, friction, stops,
dynamics, integration) costs about 1 us.

Dynamics (the same rigid-body model Pinocchio builds from the URDF; tests/sim_bus/test_planar.py
checks the accelerations against `pinocchio.aba` at random states): coordinates
q = [x, z, pitch, knee, hip] with body angles phi3 = pitch, phi2 = phi3 + s_k knee,
phi1 = phi2 + s_h hip (rotations about +y). Each body's centre of mass c_i has the linear
Jacobian J_i and angular Jacobian Jw_i, so

    M(q) = sum_i m_i J_i^T J_i + I_i Jw_i^T Jw_i
    M(q) qdd = tau - sum_i m_i J_i^T (Jdot_i qd - g),   g = (0, -gravity)

where Jdot_i qd is the centripetal acceleration of c_i (each rotation at rate w about +y adds
-w^2 r for the arm r from its joint), solved by a 5 x 5 Cholesky factorisation.

Contact, friction and stops are those of the module docstring of `sim_bus.physics`. Arrays:
state (10,) = q then qd; contacts (n, 4) = active, anchor, fx, fz per contact point;
geometry (n, 3) = body index (0 link3, 1 link2, 2 link1), local x, local z;
bodies (3, 6) = mass, com x, com z, inertia about the com (y), joint x, joint z (the joint's
placement in its parent's frame; unused for link3); params: in `PARAM_NAMES` order.

The functions have explicit signatures, so numba compiles them once, at import (about 3 s the
first time on a machine; later imports load numba's cache beside this file, or from
NUMBA_CACHE_DIR where the package's folder is read-only), and never again mid-run.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

PARAM_NAMES = ("normal_stiffness", "normal_damping", "tangential_stiffness", "tangential_damping",
               "friction", "contact_enabled", "gravity", "viscous_knee", "viscous_hip", "coulomb_knee",
               "coulomb_hip", "coulomb_velocity", "stop_stiffness", "stop_damping", "limit_knee",
               "limit_hip", "sign_knee", "sign_hip")
# Each parameter's index by name (numba reads these globals as constants when it compiles).
(_K_N, _D_N, _K_T, _D_T, _MU, _CONTACT, _GRAVITY, _VISC_KNEE, _VISC_HIP, _COUL_KNEE, _COUL_HIP, _COUL_V,
 _STOP_K, _STOP_D, _LIMIT_KNEE, _LIMIT_HIP, _SIGN_KNEE, _SIGN_HIP) = range(len(PARAM_NAMES))
assert PARAM_NAMES.index("sign_hip") == _SIGN_HIP and PARAM_NAMES.index("gravity") == _GRAVITY

_F64 = "float64"
_VEC = "float64[::1]"
_MAT = "float64[:, ::1]"


@njit(f"{_F64}({_F64}, {_F64}, {_F64}, {_F64}, {_F64}, {_F64}, {_F64}, {_F64})", cache=True)
def _passive(angle: float, rate: float, limit: float, viscous: float, coulomb: float, vc: float,
             stop_k: float, stop_d: float) -> float:
    """Viscous and smoothed Coulomb friction plus the one-sided mechanical stop, N m."""
    tau = -viscous * rate
    if coulomb > 0.0:
        tau -= coulomb * math.tanh(rate / vc)
    over = 0.0
    if angle > limit:
        over = angle - limit
    elif angle < -limit:
        over = angle + limit
    if over != 0.0:
        push = -stop_k * over - stop_d * rate
        # A stop pushes back, never pulls the joint into the limit.
        if over > 0.0:
            tau += min(push, 0.0)
        else:
            tau += max(push, 0.0)
    return tau


@njit(f"{_VEC}({_VEC}, {_MAT}, {_F64}, {_F64}, {_F64}, {_VEC})", cache=True)
def accelerations(state: np.ndarray, bodies: np.ndarray, gravity: float, sk: float, sh: float,
                  gen: np.ndarray) -> np.ndarray:
    """qdd (5,) for the generalised forces `gen` (5,) at `state` (10,)."""
    phi3 = state[2]
    phi2 = phi3 + sk * state[3]
    phi1 = phi2 + sh * state[4]
    w3 = state[7]
    w2 = w3 + sk * state[8]
    w1 = w2 + sh * state[9]
    phis = (phi3, phi2, phi1)
    ws = (w3, w2, w1)
    # Joint origins o_i and the centripetal acceleration of each origin.
    ox = np.empty(3)
    oz = np.empty(3)
    ax = np.zeros(3)
    az = np.zeros(3)
    ox[0], oz[0] = state[0], state[1]
    for i in range(1, 3):
        c, s = math.cos(phis[i - 1]), math.sin(phis[i - 1])
        px, pz = bodies[i, 4], bodies[i, 5]
        rx, rz = c * px + s * pz, -s * px + c * pz
        ox[i], oz[i] = ox[i - 1] + rx, oz[i - 1] + rz
        w = ws[i - 1]
        ax[i], az[i] = ax[i - 1] - w * w * rx, az[i - 1] - w * w * rz
    # Rotation column signs: coordinate 2 turns every body, 3 (knee) links 2 and 1, 4 (hip) link 1.
    col_sign = (1.0, sk, sh)
    m_mat = np.zeros((5, 5))
    rhs = gen.copy()
    jac = np.zeros((2, 5))
    jw = np.zeros(5)
    for i in range(3):
        m, lx, lz, inertia = bodies[i, 0], bodies[i, 1], bodies[i, 2], bodies[i, 3]
        c, s = math.cos(phis[i]), math.sin(phis[i])
        cx = ox[i] + c * lx + s * lz
        cz = oz[i] - s * lx + c * lz
        jac[:, :] = 0.0
        jw[:] = 0.0
        jac[0, 0] = 1.0
        jac[1, 1] = 1.0
        for j in range(i + 1):
            # omega x r for a rotation about +y at joint j: (r_z, -r_x).
            jac[0, 2 + j] = col_sign[j] * (cz - oz[j])
            jac[1, 2 + j] = -col_sign[j] * (cx - ox[j])
            jw[2 + j] = col_sign[j]
        w = ws[i]
        bx = ax[i] - w * w * (cx - ox[i])
        bz = az[i] - w * w * (cz - oz[i]) + gravity
        for a in range(5):
            rhs[a] -= m * (jac[0, a] * bx + jac[1, a] * bz)
            for b in range(5):
                m_mat[a, b] += m * (jac[0, a] * jac[0, b] + jac[1, a] * jac[1, b]) + inertia * jw[a] * jw[b]
    # Cholesky M = L L^T, then two triangular solves.
    low = np.zeros((5, 5))
    for a in range(5):
        for b in range(a + 1):
            acc = m_mat[a, b]
            for k in range(b):
                acc -= low[a, k] * low[b, k]
            if a == b:
                low[a, a] = math.sqrt(acc)
            else:
                low[a, b] = acc / low[b, b]
    y = np.empty(5)
    for a in range(5):
        acc = rhs[a]
        for k in range(a):
            acc -= low[a, k] * y[k]
        y[a] = acc / low[a, a]
    out = np.empty(5)
    for a in range(4, -1, -1):
        acc = y[a]
        for k in range(a + 1, 5):
            acc -= low[k, a] * out[k]
        out[a] = acc / low[a, a]
    return out


@njit(f"void({_VEC}, {_MAT}, {_MAT}, {_MAT}, {_VEC}, {_F64}, {_F64}, {_F64}, int64)", cache=True)
def step(state: np.ndarray, contacts: np.ndarray, geometry: np.ndarray, bodies: np.ndarray,
         params: np.ndarray, tau_hip: float, tau_knee: float, h: float, substeps: int) -> None:
    """Advance `substeps` semi-implicit Euler steps of `h` seconds in place, torques held (N m)."""
    k, d = params[_K_N], params[_D_N]
    kt, dtg, mu = params[_K_T], params[_D_T], params[_MU]
    contact_enabled = params[_CONTACT] != 0.0
    gravity = params[_GRAVITY]
    sk, sh = params[_SIGN_KNEE], params[_SIGN_HIP]
    gen = np.zeros(5)
    for _ in range(substeps):
        phi3 = state[2]
        phi2 = phi3 + sk * state[3]
        phi1 = phi2 + sh * state[4]
        c3, s3, c2, s2, c1, s1 = math.cos(phi3), math.sin(phi3), math.cos(phi2), math.sin(phi2), \
            math.cos(phi1), math.sin(phi1)
        x3, z3 = state[0], state[1]
        x2 = x3 + c3 * bodies[1, 4] + s3 * bodies[1, 5]
        z2 = z3 - s3 * bodies[1, 4] + c3 * bodies[1, 5]
        x1 = x2 + c2 * bodies[2, 4] + s2 * bodies[2, 5]
        z1 = z2 - s2 * bodies[2, 4] + c2 * bodies[2, 5]
        w3 = state[7]
        w2 = w3 + sk * state[8]
        w1 = w2 + sh * state[9]
        gx = gz = g3 = gk = gh = 0.0
        if contact_enabled:
            for n in range(geometry.shape[0]):
                body, lx, lz = int(geometry[n, 0]), geometry[n, 1], geometry[n, 2]
                if body == 0:
                    ox, oz, cs, sn = x3, z3, c3, s3
                elif body == 1:
                    ox, oz, cs, sn = x2, z2, c2, s2
                else:
                    ox, oz, cs, sn = x1, z1, c1, s1
                pz = oz - sn * lx + cs * lz
                if pz >= 0.0:
                    contacts[n, 0] = 0.0
                    contacts[n, 2] = 0.0
                    contacts[n, 3] = 0.0
                    continue
                px = ox + cs * lx + sn * lz
                vx = state[5] + w3 * (pz - z3)
                vz = state[6] - w3 * (px - x3)
                if body >= 1:
                    vx += (w2 - w3) * (pz - z2)
                    vz -= (w2 - w3) * (px - x2)
                if body == 2:
                    vx += (w1 - w2) * (pz - z1)
                    vz -= (w1 - w2) * (px - x1)
                fz = -k * pz - d * vz
                if fz < 0.0:
                    fz = 0.0
                if contacts[n, 0] == 0.0:
                    contacts[n, 0] = 1.0
                    contacts[n, 1] = px
                fx = -kt * (px - contacts[n, 1]) - dtg * vx
                fmax = mu * fz
                # Stick-slip: past the friction cone the anchor slides to the cone's edge.
                if fx > fmax:
                    fx = fmax
                    contacts[n, 1] = px + fmax / kt
                elif fx < -fmax:
                    fx = -fmax
                    contacts[n, 1] = px - fmax / kt
                contacts[n, 2] = fx
                contacts[n, 3] = fz
                gx += fx
                gz += fz
                g3 += fx * (pz - z3) - fz * (px - x3)
                if body >= 1:
                    gk += sk * (fx * (pz - z2) - fz * (px - x2))
                if body == 2:
                    gh += sh * (fx * (pz - z1) - fz * (px - x1))
        gk += tau_knee + _passive(state[3], state[8], params[_LIMIT_KNEE], params[_VISC_KNEE],
                                  params[_COUL_KNEE], params[_COUL_V], params[_STOP_K], params[_STOP_D])
        gh += tau_hip + _passive(state[4], state[9], params[_LIMIT_HIP], params[_VISC_HIP],
                                 params[_COUL_HIP], params[_COUL_V], params[_STOP_K], params[_STOP_D])
        gen[0], gen[1], gen[2], gen[3], gen[4] = gx, gz, g3, gk, gh
        acc = accelerations(state, bodies, gravity, sk, sh, gen)
        # Semi-implicit Euler: the new velocity moves the position.
        for i in range(5):
            state[5 + i] += h * acc[i]
            state[i] += h * state[5 + i]
