"""The compiled physics step: the one home of the rigid-body + rotor equations and ground contact.

Both the single-flight :class:`sitl_plant.plant.Plant` (so ``eigenquad sim``, the MAVLink plant and
campaigns) and the batched driver :func:`step_batch` (N vehicles, state as an (N, 13 + n) array)
call the same numba-compiled functions here, so one seed gives one flight in both: the batch is a
loop over vehicles around the scalar kernel, not numpy over a vehicle axis (which rounds
differently, by ulps that a tumble amplifies).

The arithmetic was written in the order of the pure-Python step it replaced, operation for
operation (numba compiles without fast-math, so no re-association and no fused multiply-add), and
its flights were bit-for-bit those of the pure-Python plant; since this is the plant's only home,
its squares are ``x * x`` rather than CPython's ``pow(x, 2)`` (an ulp apart about once in a
thousand, 12 ns a square faster).  The equations and their derivation are documented in
:mod:`sitl_plant.rigid_body`.

The sensors' measurement (:func:`imu_sample`, :func:`position_sample`) is compiled too, drawing its
noise from a per-vehicle buffer of standard normal deviates (``buf`` from index ``i``) that the
caller refills from the vehicle's own generator (:class:`sitl_plant.sensors.GaussianStream`): a
vehicle's noise is its own seeded stream, whatever batch it flies in.

Constants are plain float64 arrays so that a batch can carry one airframe per vehicle:

``rotors`` (n, 11), one row per rotor
    x, y (m, body FRD), spin (+1 cw seen from above), kT (N/(rad/s)²), kQ (N m/(rad/s)²),
    I_r (kg m²), kind (0 duty, 1 speed, 2 thrust: :mod:`mixer.motor`), then the motor law's
    constants a, b, c, d (duty: K, kQ/G1, G1/I_r, G2/I_r; speed and thrust: ω_max, 1/τ_up,
    1/τ_down, 0).
``body`` (7,)
    mass (kg), I_x, I_y, I_z (kg m²), gravity (m/s², 0 when switched off), aerodynamic torques
    on (1.0) or off (0.0), thrust on (1.0) or off (0.0).
``load`` (14,), the external load (scenario events: wind through the drag model, impulses)
    kind (0 none, 1 applied force and torque only, 2 drag too), drag c_x, c_y, c_z (N/(m/s),
    body FRD), k_r (N/(m/s) per rad/s), wind (m/s, NED, the air's velocity), force (N, NED),
    torque (N m, body FRD).  Kind 0 skips all of it: a flight without events and without a
    ``[drag]`` table computes what it computed before loads existed, bit for bit.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from eigenquad_core import compiled  # noqa: F401 - the quaternion functions, compiled
from eigenquad_core import quaternion as quat

N_BODY = 13  # states before the rotor speeds
ROTOR_COLUMNS = 11
BODY_COLUMNS = 7
LOAD_COLUMNS = 14
NO_LOAD, FORCE_ONLY, WITH_DRAG = 0.0, 1.0, 2.0  # kinds as stored in ``load[0]``
DUTY, SPEED = 0.0, 1.0  # kinds as stored in ``rotors`` (mixer.motor's DUTY, SPEED)

# The quaternion algebra stays in its one home: the same Python functions, compiled here
# (rotate registered so that compiled code calling it, as rotate_inverse does, gets it compiled).
_as_euler, _from_yaw, _rotate_inverse = quat.as_euler, quat.from_yaw, quat.rotate_inverse

@numba.njit(cache=True)
def external_force(s, load):
    """External force on state ``s``, N, NED: the applied force plus, with drag, the drag of the
    air-relative velocity ``u = v − wind`` in body axes (rotor drag grows with Σ ω_j)::

        F_b = (−(c_x + k_r Σω_j) u_bx, −(c_y + k_r Σω_j) u_by, −c_z u_bz),   F = R(q) F_b

    Parameters
    ----------
    s : ndarray, shape (13 + n,)
        State.
    load : ndarray, shape (14,)
        External load (module docstring), kind not 0.

    Returns
    -------
    tuple of 3 float
        N, NED.
    """
    fx, fy, fz = load[8], load[9], load[10]
    if load[0] != WITH_DRAG:
        return fx, fy, fz
    cx, cy, cz, kr = load[1], load[2], load[3], load[4]
    ux, uy, uz = s[3] - load[5], s[4] - load[6], s[5] - load[7]  # air-relative velocity, NED
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    # R(q) written out once (body to NED): v_b = Rᵀ u, then F = R F_b (quaternion.rotate's
    # rotation, as a matrix because both directions are needed).
    r00, r11, r22 = (1.0 - 2.0 * (qy * qy + qz * qz), 1.0 - 2.0 * (qx * qx + qz * qz),
                     1.0 - 2.0 * (qx * qx + qy * qy))
    r01, r10 = 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qy + qw * qz)
    r02, r20 = 2.0 * (qx * qz + qw * qy), 2.0 * (qx * qz - qw * qy)
    r12, r21 = 2.0 * (qy * qz - qw * qx), 2.0 * (qy * qz + qw * qx)
    speeds = 0.0
    for j in range(N_BODY, s.shape[0]):
        speeds += s[j]
    spin = kr * speeds
    bx = -(cx + spin) * (r00 * ux + r10 * uy + r20 * uz)
    by = -(cy + spin) * (r01 * ux + r11 * uy + r21 * uz)
    bz = -cz * (r02 * ux + r12 * uy + r22 * uz)
    return (fx + r00 * bx + r01 * by + r02 * bz, fy + r10 * bx + r11 * by + r12 * bz,
            fz + r20 * bx + r21 * by + r22 * bz)


@numba.njit(cache=True)
def _rigid_body(s, u, rotors, body, out):
    """:func:`derivative` without the external load: the rigid body and its rotors."""
    aero, use_thrust = body[5] != 0.0, body[6] != 0.0
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    p, q, r = s[10], s[11], s[12]
    thrust = mx = my = mz = h = 0.0
    for j in range(rotors.shape[0]):
        x, y, spin, kt, kq, ir = (rotors[j, 0], rotors[j, 1], rotors[j, 2], rotors[j, 3],
                                  rotors[j, 4], rotors[j, 5])
        kind, a, b, c, d = rotors[j, 6], rotors[j, 7], rotors[j, 8], rotors[j, 9], rotors[j, 10]
        w = s[N_BODY + j]
        if kind == DUTY:
            err = u[j] - (a * w + b * w * w)
            wd = (c if err >= 0.0 else d) * err
        else:
            target = a * (u[j] if kind == SPEED else math.sqrt(u[j]))
            wd = (target - w) * (b if target >= w else c)
        t = kt * w * w
        thrust += t
        if aero:
            mx -= y * t
            my += x * t
            mz -= spin * kq * w * w
        mz -= spin * ir * wd
        h += spin * ir * w
        out[N_BODY + j] = wd
    ix, iy, iz = body[1], body[2], body[3]
    hx, hy, hz = ix * p, iy * q, iz * r + h
    f = -thrust / body[0] if use_thrust else 0.0
    out[0], out[1], out[2] = s[3], s[4], s[5]
    # q ⊗ (0, 0, f) ⊗ q*: the third column of R times f.
    out[3] = 2.0 * (qx * qz + qw * qy) * f
    out[4] = 2.0 * (qy * qz - qw * qx) * f
    out[5] = (1.0 - 2.0 * (qx * qx + qy * qy)) * f + body[4]
    out[6] = 0.5 * (-qx * p - qy * q - qz * r)
    out[7] = 0.5 * (qw * p + qy * r - qz * q)
    out[8] = 0.5 * (qw * q + qz * p - qx * r)
    out[9] = 0.5 * (qw * r + qx * q - qy * p)
    out[10] = (mx - (q * hz - r * hy)) / ix
    out[11] = (my - (r * hx - p * hz)) / iy
    out[12] = (mz - (p * hy - q * hx)) / iz


@numba.njit(cache=True)
def derivative(s, u, rotors, body, load, out):
    """Time derivative of the state for held motor commands, written into ``out``.

    Parameters
    ----------
    s : ndarray, shape (13 + n,)
        State (position m, velocity m/s NED, q, body rates rad/s, rotor speeds rad/s).
    u : ndarray, shape (n,)
        Motor commands, 0..1.
    rotors : ndarray, shape (n, 11)
        Rotor constants (module docstring).
    body : ndarray, shape (7,)
        Body constants (module docstring).
    load : ndarray, shape (14,)
        External load (module docstring).
    out : ndarray, shape (13 + n,)
        Receives ds/dt.
    """
    _rigid_body(s, u, rotors, body, out)
    if load[0] != NO_LOAD:
        _add_load(s, body, load, out)


@numba.njit(cache=True)
def _add_load(s, body, load, out):
    """The external load's terms of ds/dt: F/m on v̇ (NED), I⁻¹ τ on ω̇ (body)."""
    ex, ey, ez = external_force(s, load)
    m = body[0]
    out[3] += ex / m
    out[4] += ey / m
    out[5] += ez / m
    out[10] += load[11] / body[1]
    out[11] += load[12] / body[2]
    out[12] += load[13] / body[3]


@numba.njit(cache=True)
def acceleration(s, rotors, body, load, out):
    """NED acceleration (m/s²) of state ``s`` into ``out`` (shape (3,)): the translational part
    of :func:`derivative`, which depends on the rotor speeds, not on the commands.

    Parameters
    ----------
    s : ndarray, shape (13 + n,)
        State.
    rotors : ndarray, shape (n, 11)
        Rotor constants.
    body : ndarray, shape (7,)
        Body constants.
    load : ndarray, shape (14,)
        External load.
    out : ndarray, shape (3,)
        Receives the acceleration.
    """
    m = body[0]
    ex = ey = ez = 0.0
    if load[0] != NO_LOAD:
        ex, ey, ez = external_force(s, load)
        ex, ey, ez = ex / m, ey / m, ez / m
    if body[6] == 0.0:
        out[0], out[1], out[2] = ex, ey, body[4] + ez
        return
    # The rotors' thrust as _rigid_body sums it (kT ω ω, from 0): the kernel is the plant's only
    # home, so its squares need not be the C library's pow (13 ns each, x * x 1 ns).
    thrust = 0.0
    for j in range(rotors.shape[0]):
        w = s[N_BODY + j]
        thrust += rotors[j, 3] * w * w
    f = -thrust / m
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    out[0] = 2.0 * (qx * qz + qw * qy) * f
    out[1] = 2.0 * (qy * qz - qw * qx) * f
    out[2] = (1.0 - 2.0 * (qx * qx + qy * qy)) * f + body[4]
    if load[0] != NO_LOAD:  # only then: adding 0.0 would turn a -0.0 into 0.0
        out[0] += ex
        out[1] += ey
        out[2] += ez


@numba.njit(cache=True)
def rk4_step(s, u, dt, rotors, body, load, out, work):
    """One classical RK4 step of length dt (s), commands held; q renormalized, rotor speeds ≥ 0.

    Parameters
    ----------
    s : ndarray, shape (13 + n,)
        State now.
    u : ndarray, shape (n,)
        Motor commands, 0..1.
    dt : float
        Step, s.
    rotors : ndarray, shape (n, 11)
        Rotor constants.
    body : ndarray, shape (7,)
        Body constants.
    load : ndarray, shape (14,)
        External load, held over the step.
    out : ndarray, shape (13 + n,)
        Receives the state after dt (may not be ``s``).
    work : ndarray, shape (5, 13 + n)
        Scratch space (the four slopes and an intermediate state): no allocation in the step.
    """
    k = s.shape[0]
    k1, k2, k3, k4, tmp = work[0], work[1], work[2], work[3], work[4]
    h2 = 0.5 * dt
    # derivative() spelled out, its load test made once a step: called through derivative, the
    # load's code in the slope function costs the unloaded step 50 % (0.40 -> 0.60 us a
    # vehicle-step in a batch of 100), here 10 %.
    loaded = load[0] != NO_LOAD
    _rigid_body(s, u, rotors, body, k1)
    if loaded:
        _add_load(s, body, load, k1)
    for i in range(k):
        tmp[i] = s[i] + h2 * k1[i]
    _rigid_body(tmp, u, rotors, body, k2)
    if loaded:
        _add_load(tmp, body, load, k2)
    for i in range(k):
        tmp[i] = s[i] + h2 * k2[i]
    _rigid_body(tmp, u, rotors, body, k3)
    if loaded:
        _add_load(tmp, body, load, k3)
    for i in range(k):
        tmp[i] = s[i] + dt * k3[i]
    _rigid_body(tmp, u, rotors, body, k4)
    if loaded:
        _add_load(tmp, body, load, k4)
    h6 = dt / 6.0
    for i in range(k):
        out[i] = s[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
    n = math.sqrt(out[6] * out[6] + out[7] * out[7] + out[8] * out[8] + out[9] * out[9])
    for i in range(6, 10):
        out[i] /= n
    for i in range(N_BODY, k):
        if out[i] < 0.0:
            out[i] = 0.0


@numba.njit(cache=True)
def plant_step(s, u, dt, rotors, body, load, ground, on_ground, out, work):
    """One physics step with ground contact (the plane NED z = ``ground``).

    On the ground the body rests (no motion, levelled to its heading, where it stood) until the
    net vertical force points up; in the air, crossing the plane is a touchdown.

    Parameters
    ----------
    s : ndarray, shape (13 + n,)
        State now.
    u : ndarray, shape (n,)
        Motor commands, 0..1.
    dt : float
        Step, s.
    rotors : ndarray, shape (n, 11)
        Rotor constants.
    body : ndarray, shape (7,)
        Body constants.
    load : ndarray, shape (14,)
        External load.
    ground : float
        NED z of the ground plane, m.
    on_ground : bool
        Resting on the ground now.
    out : ndarray, shape (13 + n,)
        Receives the state after the step (may not be ``s``).
    work : ndarray, shape (5, 13 + n)
        Scratch space.

    Returns
    -------
    on_ground : bool
        Resting on the ground after the step.
    touchdown : float
        Vertical speed (m/s, down positive) of a touchdown in this step, NaN if none.
    """
    rk4_step(s, u, dt, rotors, body, load, out, work)
    touchdown = math.nan
    if on_ground:
        derivative(out, u, rotors, body, load, work[0])
        if work[0][5] < 0.0:
            return False, touchdown
    elif out[2] > ground:
        touchdown = out[5]
    else:
        return False, touchdown
    _rest(s, ground, out)
    return True, touchdown


@numba.njit(cache=True)
def _rest(before, ground, out):
    """Hold the body on the ground: no motion, levelled to its heading, where it stood."""
    out[2] = ground
    out[0], out[1] = before[0], before[1]
    out[3] = out[4] = out[5] = 0.0
    out[10] = out[11] = out[12] = 0.0
    yaw = _as_euler((out[6], out[7], out[8], out[9]))[2]
    out[6], out[7], out[8], out[9] = _from_yaw(yaw)


@numba.njit(cache=True)
def clip_commands(raw, out) -> int:
    """Motor commands clipped to 0..1 into ``out``; a non-finite one applies as 0.

    Parameters
    ----------
    raw : ndarray, shape (n,)
        Commands as received.
    out : ndarray, shape (n,)
        Receives the commands applied.

    Returns
    -------
    int
        How many were not finite.
    """
    bad = 0
    for j in range(raw.shape[0]):
        v = raw[j]
        if not math.isfinite(v):
            bad += 1
            v = 0.0
        out[j] = min(max(v, 0.0), 1.0)
    return bad


@numba.njit(cache=True)
def step_batch(states, commands, dt, rotors, body, load, ground, on_ground, touchdown, steps):
    """Advance N vehicles by ``steps`` physics steps each, commands held, in place.

    Each vehicle goes through :func:`plant_step`, the very function the single plant calls, so a
    vehicle's trajectory is bit-identical to its single-flight one and independent of its batch.

    Parameters
    ----------
    states : ndarray, shape (N, 13 + n)
        States, advanced in place.
    commands : ndarray, shape (N, n)
        Motor commands 0..1 (already clipped: :func:`clip_commands`).
    dt : float
        Step, s.
    rotors : ndarray, shape (N, n, 11)
        Each vehicle's rotor constants.
    body : ndarray, shape (N, 7)
        Each vehicle's body constants.
    load : ndarray, shape (N, 14)
        Each vehicle's external load, held over the steps.
    ground : ndarray, shape (N,)
        NED z of each vehicle's ground plane, m.
    on_ground : ndarray of bool, shape (N,)
        Resting on the ground, updated in place.
    touchdown : ndarray, shape (N,)
        Set to the vertical speed (m/s) of a vehicle's last touchdown in these steps; left
        unchanged for a vehicle without one.
    steps : int
        Physics steps to take.

    Returns
    -------
    int
        Touchdowns in these steps, all vehicles.
    """
    n_vehicles, k = states.shape
    out, work = np.empty(k), np.empty((5, k))
    touchdowns = 0
    for _ in range(steps):
        for i in range(n_vehicles):
            s = states[i]
            on, touch = plant_step(s, commands[i], dt, rotors[i], body[i], load[i], ground[i],
                                   on_ground[i], out, work)
            on_ground[i] = on
            if not math.isnan(touch):
                touchdown[i] = touch
                touchdowns += 1
            s[:] = out
    return touchdowns


@numba.njit(cache=True)
def clip_batch(raw, out):
    """:func:`clip_commands` for N vehicles.

    Parameters
    ----------
    raw : ndarray, shape (N, n)
        Commands as received.
    out : ndarray, shape (N, n)
        Receives the commands applied.

    Returns
    -------
    ndarray of int, shape (N,)
        Non-finite commands per vehicle.
    """
    bad = np.zeros(raw.shape[0], dtype=np.int64)
    for i in range(raw.shape[0]):
        bad[i] = clip_commands(raw[i], out[i])
    return bad


# -- sensors ----------------------------------------------------------------------------------

IMU_DRAWS = 16  # deviates one noisy IMU sample takes: bias walks 3 + 3, white 3 + 3, mag 3, baro 1
IMU_COLUMNS = 10  # gyro 3 (rad/s), accel 3 (m/s², specific force), mag 3 (gauss), baro alt (m)


@numba.njit(cache=True)
def imu_sample(s, accel, gravity, field, sigma, bias, noise, buf, i, out):
    """One IMU measurement (body FRD) of state ``s``: see :mod:`sitl_plant.sensors`.

    Parameters
    ----------
    s : ndarray, shape (13 + n,)
        True state (z, attitude and body rates read).
    accel : ndarray, shape (3,)
        True NED acceleration, m/s² (zero while resting on the ground).
    gravity : float
        m/s², down.
    field : ndarray, shape (3,)
        Earth's magnetic field, gauss, NED.
    sigma : ndarray, shape (6,)
        Per-sample standard deviations: gyro white (rad/s), accel white (m/s²), gyro bias walk
        (rad/s), accel bias walk (m/s²), mag (gauss), baro (m).
    bias : ndarray, shape (6,)
        Gyro (rad/s) and accel (m/s²) biases, walked in place.
    noise : bool
        False: the true values, no deviate drawn.
    buf : ndarray
        Standard normal deviates; at least :data:`IMU_DRAWS` unread from ``i``.
    i : int
        Index of the next unread deviate.
    out : ndarray, shape (10,)
        Receives gyro, accel, mag and pressure altitude.

    Returns
    -------
    int
        Index of the next unread deviate.
    """
    q = (s[6], s[7], s[8], s[9])
    sp = _rotate_inverse(q, (accel[0], accel[1], accel[2] - gravity))
    mg = _rotate_inverse(q, (field[0], field[1], field[2]))
    alt = -s[2]
    if not noise:
        for k in range(3):
            out[k], out[3 + k], out[6 + k] = s[10 + k], sp[k], mg[k]
        out[9] = alt
        return i
    for k in range(3):  # the bias walks first, then the white noise: the order of the draws
        bias[k] = bias[k] + sigma[2] * buf[i + k]
    for k in range(3):
        bias[3 + k] = bias[3 + k] + sigma[3] * buf[i + 3 + k]
    for k in range(3):
        out[k] = (s[10 + k] + bias[k]) + sigma[0] * buf[i + 6 + k]
    for k in range(3):
        out[3 + k] = (sp[k] + bias[3 + k]) + sigma[1] * buf[i + 9 + k]
    for k in range(3):
        out[6 + k] = mg[k] + sigma[4] * buf[i + 12 + k]
    out[9] = alt + sigma[5] * buf[i + 15]
    return i + IMU_DRAWS


@numba.njit(cache=True)
def position_sample(s, sigma, drift, noise, buf, i, out):
    """One position and velocity measurement (NED) of state ``s``.

    Parameters
    ----------
    s : ndarray, shape (6,) or (13 + n,)
        True state (position and velocity read).
    sigma : ndarray, shape (5,)
        Position white noise (m), velocity white noise (m/s), drift innovation (m), drift decay
        per fix, drift on (1.0; 0.0: no drift and no deviate drawn for it).
    drift : ndarray, shape (3,)
        The Gauss-Markov position wander, m, advanced in place.
    noise : bool
        False: the true values, no deviate drawn.
    buf : ndarray
        Standard normal deviates; at least 9 unread from ``i``.
    i : int
        Index of the next unread deviate.
    out : ndarray, shape (6,)
        Receives position (m) and velocity (m/s).

    Returns
    -------
    int
        Index of the next unread deviate.
    """
    if not noise:
        for k in range(6):
            out[k] = s[k]
        return i
    px, py, pz = s[0], s[1], s[2]
    if sigma[4] != 0.0:
        a = sigma[3]
        for k in range(3):
            drift[k] = a * drift[k] + sigma[2] * buf[i + k]
        i += 3
        px, py, pz = px + drift[0], py + drift[1], pz + drift[2]
    out[0] = px + sigma[0] * buf[i]
    out[1] = py + sigma[0] * buf[i + 1]
    out[2] = pz + sigma[0] * buf[i + 2]
    for k in range(3):
        out[3 + k] = s[3 + k] + sigma[1] * buf[i + 3 + k]
    return i + 6


@numba.njit(cache=True)
def imu_batch(states, on_ground, rotors, body, load, field, sigma, bias, noise, buf, index,
              out):
    """:func:`imu_sample` for N vehicles, each from its own deviates.

    Parameters
    ----------
    states : ndarray, shape (N, 13 + n)
        True states.
    on_ground : ndarray of bool, shape (N,)
        Resting on the ground (no acceleration).
    rotors : ndarray, shape (N, n, 11)
        Rotor constants.
    body : ndarray, shape (N, 7)
        Body constants (gravity from them).
    load : ndarray, shape (N, 14)
        External loads.
    field : ndarray, shape (N, 3)
        Magnetic field at each vehicle's home, gauss, NED.
    sigma : ndarray, shape (N, 6)
        Per-sample standard deviations (:func:`imu_sample`).
    bias : ndarray, shape (N, 6)
        Gyro and accel biases, walked in place.
    noise : ndarray of bool, shape (N,)
        Noise on per vehicle.
    buf : ndarray, shape (N, B)
        Each vehicle's deviates; :data:`IMU_DRAWS` unread from its index.
    index : ndarray of int, shape (N,)
        Each vehicle's next unread deviate, advanced in place.
    out : ndarray, shape (N, 10)
        Receives the samples.

    Returns
    -------
    int
        The largest index of a noisy vehicle after the samples (0 when none is noisy).
    """
    accel = np.empty(3)
    top = 0
    for v in range(states.shape[0]):
        if on_ground[v]:
            accel[0] = accel[1] = accel[2] = 0.0
        else:
            acceleration(states[v], rotors[v], body[v], load[v], accel)
        index[v] = imu_sample(states[v], accel, body[v, 4], field[v], sigma[v], bias[v],
                              noise[v], buf[v], index[v], out[v])
        if noise[v]:
            top = max(top, index[v])
    return top


@numba.njit(cache=True)
def position_batch(states, sigma, drift, noise, buf, index, out):
    """:func:`position_sample` for N vehicles, each from its own deviates.

    Parameters
    ----------
    states : ndarray, shape (N, 13 + n)
        True states.
    sigma : ndarray, shape (N, 5)
        Each vehicle's position sensor constants (:func:`position_sample`).
    drift : ndarray, shape (N, 3)
        Position wanders, m, advanced in place.
    noise : ndarray of bool, shape (N,)
        Noise on per vehicle.
    buf : ndarray, shape (N, B)
        Each vehicle's deviates; 9 unread from its index.
    index : ndarray of int, shape (N,)
        Each vehicle's next unread deviate, advanced in place.
    out : ndarray, shape (N, 6)
        Receives position (m) and velocity (m/s), NED.

    Returns
    -------
    int
        The largest index of a noisy vehicle after the samples (0 when none is noisy).
    """
    top = 0
    for v in range(states.shape[0]):
        index[v] = position_sample(states[v], sigma[v], drift[v], noise[v], buf[v], index[v],
                                   out[v])
        if noise[v]:
            top = max(top, index[v])
    return top
