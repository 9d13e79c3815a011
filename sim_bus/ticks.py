"""The offline environment's 1 ms ticks under a servo command, compiled: what
`SimLearningEnv.advance` does between two learning steps, in one call.

Per tick, in the order of the Python objects it stands for (sim_bus.learning_env, whose state
it reads before and writes back after):

1. eq. 3.18's servo on the state estimate (learning.trial.TrialStepper.torques and
   learning.rewards.servo_joint_torque; the one-joint robot's knee lock, learning.episode),
   then the bus's command latency;
2. the motors' saturation and the physics step (sim_bus.physics.Physics.step, sim_bus.planar);
3. the sensors (sim_bus.sensors.SensorModel.sample: encoder counts, the inclinometer's
   low-pass, bias and noise from the model's block of normal draws), the bus's sensor latency,
   and the state estimator (drivers.estimator: counts to angles, the dirty derivative);
4. the task rules on the estimate: the posture's kinematics (drivers.kinematics._posture), the
   debounced readings, theta_m unwrapped, airborne and upright times (learning.task.TrialJudge),
   and the learner's cadence (TrialStepper.observe).

Every float is computed with the same operations in the same order as the Python path, so the
results are the same bit for bit (tests/sim_bus/test_ticks.py runs both side by side; the trial
records of tests/learning/test_records_reference.py go through this path). Why bit for bit: the
stand-up's outcome is chaotic in small changes (docs/DESIGN.md).

The functions have explicit signatures, so numba compiles them at import (or loads its cache),
never in the middle of a run, as sim_bus.planar. State passes as one float array `f` (the
indices below; integers, booleans and "None" are floats there: exact for tick counts below
2^53, NaN for None) beside the physics' own arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from standup.drivers.kinematics import _posture
from standup.sim_bus import planar

_NAMES = (
    # the command held (rad, dimensionless inside h, N m), the servo (N m/rad, N m s/rad, N m)
    "goal_hip", "goal_knee", "fb_hip", "fb_knee", "w_hip", "w_knee", "servo_k", "servo_b", "u_max",
    "one_joint",
    # physics: time s, tick s, substeps, torque limit N m, the applied torques N m
    "t", "dt", "substeps", "torque_limit", "tau_hip", "tau_knee",
    # sensors: the inclinometer's filter states, its gain, noise and bias (rad, rad/s), the
    # encoders' zero offsets (rad) and counts per revolution, the noise block's next index
    "pitch_f", "rate_f", "alpha", "pitch_noise", "pitch_bias", "rate_noise", "rate_bias",
    "enc_hip_offset", "enc_knee_offset", "cpr", "noise_i",
    # the estimator: rad per count, calibration (rad), its tick (s), per joint the dirty
    # derivative's gain at one tick, time constant s, last tick (NaN: none), angle, rate, samples
    "rad_per_count", "cal_hip", "cal_knee", "cal_pitch", "est_dt",
    "hip_a1", "hip_tau", "hip_k_last", "hip_angle", "hip_rate", "hip_samples",
    "knee_a1", "knee_tau", "knee_k_last", "knee_angle", "knee_rate", "knee_samples",
    "pitch", "pitch_rate", "pitch_samples", "k_tick",
    # the bus's latencies in ticks and how many entries their queues hold
    "sensor_latency", "command_latency", "n_samples", "n_torques",
    # the trial: ticks since the command, the learner's period, the trial's start s
    "since", "period", "t0",
    # the task rules (learning.task.TaskRules) and the kinematics' contact height m
    "risen_theta_m", "upright_theta_m", "hold_time", "max_airborne", "lift_height", "debounce",
    "contact_height",
    # the judge: risen, hip and head up, the six debounced readings' values and times (NaN:
    # none), theta_m's whole turns and last reading, airborne and upright since (NaN: none),
    # the outcome (0 none, 1 stood, 2 fell, 3 jumped)
    "risen", "hip_up", "head_up",
    "d_value0", "d_value1", "d_value2", "d_value3", "d_value4", "d_value5",
    "d_since0", "d_since1", "d_since2", "d_since3", "d_since4", "d_since5",
    "turns", "theta_last", "airborne_since", "upright_since", "outcome",
    # the last tick's task state: theta_m rad, head and hip heights m, the POINTS' heights
    # above the lowest m
    "theta_m", "head", "hip_height", "above0", "above1", "above2", "above3", "above4",
)
IX = {n: i for i, n in enumerate(_NAMES)}
SIZE = len(_NAMES)
(_GH, _GK, _FH, _FK, _WH, _WK, _SK, _SB, _UMAX, _ONE, _T, _DT, _SUB, _LIM, _TAUH, _TAUK, _PF, _RF, _ALPHA,
 _PN, _PB, _RN, _RB, _EHO, _EKO, _CPR, _NI, _RPC, _CH, _CK, _CP, _EDT, _HA1, _HTAU, _HKL, _HANG, _HRATE, _HS,
 _KA1, _KTAU, _KKL, _KANG, _KRATE, _KS, _PITCH, _PRATE, _PS, _KTICK, _SLAT, _CLAT, _NS, _NT, _SINCE, _PERIOD,
 _T0, _RISEN_TM, _UPRIGHT_TM, _HOLD, _MAXAIR, _LIFT, _DEB, _CONTACT_H, _RISEN, _HIPUP, _HEADUP, _DV, _, _, _,
 _, _, _DS, _, _, _, _, _, _TURNS, _TLAST, _AIR, _UPR, _OUT, _TM, _HEAD, _HIPH, _ABOVE, _, _, _, _) = range(SIZE)

_F64 = "float64"
_VEC = "float64[::1]"
_MAT = "float64[:, ::1]"

#: What `run` returns: the learner is due (or the rules decided the trial); the sensors' block
#: of normal draws is used up (draw the next, then call again).
DUE, NEED_NOISE = 0, 1

@njit(f"{_F64}({_F64}, {_F64}, {_F64}, {_F64}, {_F64}, {_F64}, {_F64})", cache=True)
def _servo(goal: float, angle: float, rate: float, feedback: float, k: float, b: float, u_max: float) -> float:
    """learning.rewards.servo_joint_torque (eq. 3.18), N m."""
    a = (k * (goal - angle) - b * rate) / u_max + feedback
    return u_max * (2.0 / math.pi) * math.atan(0.5 * math.pi * a)


@njit(f"{_F64}({_F64}, {_F64})", cache=True)
def _knee_lock(knee: float, knee_rate: float) -> float:
    """learning.episode.knee_lock_torque (KNEE_LOCK_K 300 N m/rad, KNEE_LOCK_B 6 N m s/rad)."""
    return -300.0 * knee - 6.0 * knee_rate


@njit(f"void({_VEC}, int64, {_F64}, {_F64})", cache=True)
def _dirty(f: np.ndarray, base: int, k: float, angle: float) -> None:
    """drivers.estimator.DirtyDerivative.update on f[base:base + 6] = a1, tau, k_last, angle,
    rate, samples."""
    k_last = f[base + 2]
    if not math.isnan(k_last) and k > k_last:
        gap = k - k_last
        h = gap * f[_EDT]
        raw = (angle - f[base + 3]) / h
        a = f[base] if gap == 1.0 else 1.0 - math.exp(-h / f[base + 1])
        f[base + 4] += a * (raw - f[base + 4])
    f[base + 2] = k
    f[base + 3] = angle
    f[base + 5] += 1.0


@njit(f"boolean({_VEC}, int64, {_F64}, boolean)", cache=True)
def _debounced(f: np.ndarray, i: int, t: float, raw: bool) -> bool:
    """learning.task.Debounced.update of reading i."""
    value = f[_DV + i] != 0.0
    if raw == value:
        f[_DS + i] = np.nan
    else:
        if math.isnan(f[_DS + i]):
            f[_DS + i] = t
        if t - f[_DS + i] >= f[_DEB] - 1e-9:
            value = raw
            f[_DV + i] = 1.0 if raw else 0.0
            f[_DS + i] = np.nan
    return value


@njit(f"{_F64}({_VEC}, {_F64}, {_F64}, boolean, boolean, boolean, boolean, boolean, boolean)", cache=True)
def _judge(f: np.ndarray, t: float, theta_m: float, foot: bool, knee: bool, hip: bool, head: bool,
           hip_clear: bool, head_clear: bool) -> float:
    """learning.task.TrialJudge.update with `clear` given; the outcome code."""
    if f[_OUT] != 0.0:
        return f[_OUT]
    foot = _debounced(f, 0, t, foot)
    knee = _debounced(f, 1, t, knee)
    hip = _debounced(f, 2, t, hip)
    head = _debounced(f, 3, t, head)
    hip_clear = _debounced(f, 4, t, hip_clear)
    head_clear = _debounced(f, 5, t, head_clear)
    hip_up, head_up = f[_HIPUP] != 0.0, f[_HEADUP] != 0.0
    touchdown = (hip and hip_up) or (head and head_up)
    f[_HIPUP] = 1.0 if (not hip and (hip_up or hip_clear)) else 0.0
    f[_HEADUP] = 1.0 if (not head and (head_up or head_clear)) else 0.0
    if f[_RISEN] != 0.0 and touchdown:
        f[_OUT] = 2.0
        return 2.0
    # TrialJudge._risen_angle: learning.task.Unwrapped.update, then the whole-turns test
    if not math.isnan(f[_TLAST]):
        f[_TURNS] -= np.rint((theta_m - f[_TLAST]) / (2.0 * math.pi))
    f[_TLAST] = theta_m
    unwrapped = theta_m + 2.0 * math.pi * f[_TURNS] if f[_TURNS] != 0.0 else theta_m
    a = f[_RISEN_TM]
    if (unwrapped < a or abs(theta_m) < a) and hip_clear and head_clear:
        f[_RISEN] = 1.0
    if foot or knee or hip or head:
        f[_AIR] = np.nan
    elif math.isnan(f[_AIR]):
        f[_AIR] = t
    elif t - f[_AIR] > f[_MAXAIR]:
        f[_OUT] = 3.0
        return 3.0
    if abs(theta_m) < f[_UPRIGHT_TM] and foot and not (knee or hip or head):
        if math.isnan(f[_UPR]):
            f[_UPR] = t
        if t - f[_UPR] >= f[_HOLD] - 1e-9:
            f[_OUT] = 1.0
    else:
        f[_UPR] = np.nan
    return f[_OUT]


@njit(f"int64({_VEC}, {_VEC}, {_MAT}, {_MAT}, {_MAT}, {_VEC}, {_MAT}, {_MAT}, {_VEC}, {_MAT}, {_MAT})", cache=True)
def run(f: np.ndarray, state: np.ndarray, contacts: np.ndarray, geometry: np.ndarray, bodies: np.ndarray,
        params: np.ndarray, chain: np.ndarray, frames: np.ndarray, noise: np.ndarray, samples: np.ndarray,
        torques: np.ndarray) -> int:
    """Ticks until the learner is due or the task rules decide the trial (DUE), or until the
    sensors need the next block of normal draws (NEED_NOISE, before that tick starts). `f`: the
    state (module doc), updated in place with the physics' `state` and `contacts`
    (sim_bus.planar.step's arrays). `noise`: the sensors' block. `samples` (L + 1, 4): the
    sensor latency's queue, oldest first (hip counts, knee counts, pitch rad, rate rad/s);
    `torques` (L + 1, 2): the command latency's (hip, knee N m)."""
    while True:
        if f[_NI] + 2.0 > noise.shape[0]:
            return NEED_NOISE
        # 1. eq. 3.18 on this tick's estimate, then the command's latency
        tau_h = _servo(f[_GH], f[_HANG], f[_HRATE], f[_FH], f[_SK], f[_SB], f[_UMAX])
        if f[_ONE] != 0.0:
            tau_k = _knee_lock(f[_KANG], f[_KRATE])
        else:
            tau_k = _servo(f[_GK], f[_KANG], f[_KRATE], f[_FK], f[_SK], f[_SB], f[_UMAX])
        if f[_CLAT] != 0.0:
            n = int(f[_NT])
            torques[n, 0], torques[n, 1] = tau_h, tau_k
            n += 1
            if n > f[_CLAT]:
                tau_h, tau_k = torques[0, 0], torques[0, 1]
                for i in range(n - 1):
                    torques[i, 0], torques[i, 1] = torques[i + 1, 0], torques[i + 1, 1]
                n -= 1
            else:
                tau_h, tau_k = 0.0, 0.0
            f[_NT] = n
        # 2. the motors' saturation and the physics step (Physics.step)
        lim = f[_LIM]
        if not (math.isfinite(tau_h) and math.isfinite(tau_k)):
            tau_h = tau_k = 0.0
        tau_h = min(lim, max(-lim, tau_h))
        tau_k = min(lim, max(-lim, tau_k))
        f[_TAUH], f[_TAUK] = tau_h, tau_k
        substeps = int(f[_SUB])
        planar.step(state, contacts, geometry, bodies, params, tau_h + f[_WH], tau_k + f[_WK],
                    f[_DT] / substeps, substeps)
        f[_T] += f[_DT]
        # 3. the sensors (SensorModel.sample on hip q[4], knee q[3], pitch q[2], its rate v[2])
        f[_PF] += f[_ALPHA] * (state[2] - f[_PF])
        f[_RF] += f[_ALPHA] * (state[7] - f[_RF])
        i = int(f[_NI])
        n1, n2 = noise[i], noise[i + 1]
        f[_NI] = i + 2
        cpr = f[_CPR]
        # + 0.0: an integer count has no sign of zero (-0.0 would give the angle -0.0)
        hip_counts = np.rint((state[4] + f[_EHO]) * cpr / (2.0 * math.pi)) + 0.0
        knee_counts = np.rint((state[3] + f[_EKO]) * cpr / (2.0 * math.pi)) + 0.0
        pitch = f[_PF] + f[_PB] + f[_PN] * n1
        pitch_rate = f[_RF] + f[_RB] + f[_RN] * n2
        if f[_SLAT] != 0.0:
            n = int(f[_NS])
            samples[n, 0], samples[n, 1], samples[n, 2], samples[n, 3] = hip_counts, knee_counts, pitch, pitch_rate
            n += 1
            hip_counts, knee_counts, pitch, pitch_rate = samples[0, 0], samples[0, 1], samples[0, 2], samples[0, 3]
            if n > f[_SLAT]:
                for j in range(n - 1):
                    for c in range(4):
                        samples[j, c] = samples[j + 1, c]
                n -= 1
            f[_NS] = n
        # the estimator (StateEstimator.feed at tick k_tick)
        k = f[_KTICK]
        _dirty(f, _HA1, k, hip_counts * f[_RPC] - f[_CH])
        _dirty(f, _KA1, k, knee_counts * f[_RPC] - f[_CK])
        f[_PITCH], f[_PRATE] = pitch - f[_CP], pitch_rate
        f[_PS] += 1.0
        f[_KTICK] = k + 1.0
        # 4. the task rules on the estimate (TrialStepper.observe)
        f[_SINCE] += 1.0
        theta_m, head, hip_height, a0, a1, a2, a3, a4 = _posture(f[_PITCH], f[_HANG], f[_KANG], chain, frames)
        f[_TM], f[_HEAD], f[_HIPH] = theta_m, head, hip_height
        f[_ABOVE], f[_ABOVE + 1], f[_ABOVE + 2], f[_ABOVE + 3], f[_ABOVE + 4] = a0, a1, a2, a3, a4
        h = f[_CONTACT_H]
        lift = f[_LIFT]
        out = _judge(f, f[_T] - f[_T0], theta_m, a0 <= h or a1 <= h, a2 <= h, a3 <= h, a4 <= h, a3 > lift, a4 > lift)
        if out != 0.0 or f[_SINCE] >= f[_PERIOD]:
            return DUE
