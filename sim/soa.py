"""The built-in stages written per component, for the fused GPU step (`sim/fused.py`).

The public `SimData` keeps the component axis last, `(W, D, 3)` and so on. A GPU kernel that keeps
a drone's state in registers needs every component as its own array (lane) instead: the fused
kernel loads each component of the state, the controller memories and the parameters as one lane
per drone of its block, runs the stages of `sim/stages.py` on tuples of such lanes through the
kit `SOA` below, and stores what changed back into the public layout. The dynamics, integrators
and Mellinger controller here follow `sim/dynamics.py`, `sim/integration.py` and
`sim/control/mellinger.py` operation for operation; `tests/sim/test_fused.py` holds the two to
the same results in float32 and float64.

A tuple `Vec` stands for an array whose last axis is split; a tuple of tuples `Mat` for a split
`(..., 3, 3)` matrix, `m[i][j]` being entry (i, j) (`sim.lanes`, whose vector algebra this module
uses). The body-rate stage is written once, on lanes, in `sim/control/mellinger.py`, and user models
registered in `sim.models` are written once too. The rotations, dynamics, integrators and the
other controller stages still have a hand-written array form beside the lane form here: XLA's CPU
compiler runs whole models in lane form 3-100x slower (BENCHMARKS.md, "Models written once").
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from sim import fastmath
from sim import lanes as ln
from sim.config import Dynamics, Integrator
from sim.control import mellinger
from sim.control.mellinger import MellingerParams
from sim.fastmath import half_angle_terms
from sim.lanes import Mat, Vec
from sim.rotation import heading
from sim.stages import ArrayKit, StageFn, twin
from sim.state import SimState, SimStateDeriv

RPM_TO_RAD_S = 2.0 * jnp.pi / 60.0


# Rotations (sim/rotation.py) ----------------------------------------------------------------------


def quat_to_matrix(q: Vec) -> Mat:
    """Per-component `sim.rotation.quat_to_matrix`: rotation matrix of a scalar-last quaternion."""
    x, y, z, w = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, xw, yw, zw = x * y, x * z, y * z, x * w, y * w, z * w
    return (
        (1 - 2 * (yy + zz), 2 * (xy - zw), 2 * (xz + yw)),
        (2 * (xy + zw), 1 - 2 * (xx + zz), 2 * (yz - xw)),
        (2 * (xz - yw), 2 * (yz + xw), 1 - 2 * (xx + yy)),
    )


def _quat_multiply(q: Vec, p: Vec) -> Vec:
    x1, y1, z1, w1 = q
    x2, y2, z2, w2 = p
    return (
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    )


def _quat_from_small_rotvec(v: Vec) -> Vec:
    half_sinc, w = half_angle_terms(ln.vsum([x * x for x in v]))
    return (v[0] * half_sinc, v[1] * half_sinc, v[2] * half_sinc, w)


def _rotate_body(q: Vec, rotvec: Vec) -> Vec:
    out = _quat_multiply(q, _quat_from_small_rotvec(rotvec))
    n = ln.norm(out)
    return tuple(x / n for x in out)


def _quat_to_euler(q: Vec) -> Vec:
    x, y, z, w = q
    roll = fastmath.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = fastmath.asin(jnp.clip(2 * (w * y - x * z), -1.0, 1.0))
    return roll, pitch, heading(x, y, z, w)


def _euler_to_matrix(rpy: Vec) -> Mat:
    sr, cr = fastmath.sincos(rpy[0])
    sp, cp = fastmath.sincos(rpy[1])
    sy, cy = fastmath.sincos(rpy[2])
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def _euler_sincos(rot: Mat) -> Vec:
    cp_sq = rot[2][1] * rot[2][1] + rot[2][2] * rot[2][2]
    level = cp_sq > 0
    safe_cp = jnp.sqrt(jnp.where(level, cp_sq, 1.0))
    sr = jnp.where(level, rot[2][1] / safe_cp, 0.0)
    cr = jnp.where(level, rot[2][2] / safe_cp, 1.0)
    return sr, cr, jnp.clip(-rot[2][0], -1.0, 1.0), jnp.where(level, safe_cp, 0.0)


def _euler_rates(sincos: Vec, w: Vec) -> Vec:
    sr, cr, sp, cp = sincos
    wx, wy, wz = w
    turn = (sr * wy + cr * wz) / cp
    return wx + sp * turn, cr * wy - sr * wz, turn


def _ang_acc(sincos: Vec, rpy_dot: Vec, rpy_ddot: Vec) -> Vec:
    sr, cr, sp, cp = sincos
    rd, pd, yd = rpy_dot
    rdd, pdd, ydd = rpy_ddot
    wx = rdd - sp * ydd - cp * pd * yd
    wy = cr * pdd + sr * cp * ydd - sr * rd * pd + (cr * rd * cp - sr * sp * pd) * yd
    wz = -sr * pdd + cr * cp * ydd - cr * rd * pd + (-sr * rd * cp - cr * sp * pd) * yd
    return wx, wy, wz


# Dynamics (sim/dynamics.py) -----------------------------------------------------------------------


def _body_drag(rot: Mat, drag: Mat, vel: Vec) -> Vec:
    return ln.matvec(rot, ln.matvec(drag, ln.matvec_t(rot, vel)))


def rotor_thrusts(p: object, rpm: Vec) -> Vec:
    """Thrust of each rotor, k0 + k1 w + k2 w^2 [N], at rotor speeds `rpm` [RPM]."""
    tc = p.thrust_coef
    return tuple(tc[0] + tc[1] * r + tc[2] * r * r for r in rpm)


def first_principles(s: SimState, cmd: Vec, p: object) -> SimStateDeriv:
    """Per-component `sim.dynamics.first_principles` (cmd: four rotor speeds [RPM])."""
    rpm = s.rotor_vel
    rise, fall = p.rotor_dyn_rise, p.rotor_dyn_fall
    rotor_acc = tuple(
        jnp.where(c > r, rise[0] * (c - r) + rise[1] * (c * c - r * r), fall[0] * (c - r) + fall[1] * (c * c - r * r))
        for c, r in zip(cmd, rpm, strict=True)
    )
    qc = p.torque_coef
    thrusts = rotor_thrusts(p, rpm)
    drags = tuple(qc[0] + qc[1] * r + qc[2] * r * r for r in rpm)
    rot = quat_to_matrix(s.quat)
    total = ln.vsum(thrusts)
    drag = _body_drag(rot, p.drag_matrix, s.vel)
    force = tuple(rot[i][2] * total + drag[i] + s.force[i] for i in range(3))
    mass = p.mass[0]
    acc = tuple(p.gravity[i] + force[i] / mass for i in range(3))

    arm, w = p.arm_length[0], s.ang_vel
    h = p.prop_inertia[0] * ln.mix(2, tuple(r * RPM_TO_RAD_S for r in rpm))
    h_dot = p.prop_inertia[0] * ln.mix(2, tuple(a * RPM_TO_RAD_S for a in rotor_acc))
    torque = (arm * ln.mix(0, thrusts) + w[1] * h, arm * ln.mix(1, thrusts) - w[0] * h, ln.mix(2, drags) + h_dot)
    ext, gyro = ln.matvec_t(rot, s.torque), ln.cross(w, ln.matvec(p.J, w))
    torque = tuple(torque[i] + ext[i] - gyro[i] for i in range(3))
    ang_acc = ln.matvec(p.J_inv, torque)
    return SimStateDeriv(vel=s.vel, ang_vel=w, acc=acc, ang_acc=ang_acc, rotor_acc=rotor_acc)


def _so_rpy_common(s: SimState, cmd: Vec, p: object, thrust: jax.Array) -> tuple[Mat, Vec, Vec]:
    rot = quat_to_matrix(s.quat)
    rpy, sincos = _quat_to_euler(s.quat), _euler_sincos(rot)
    rpy_dot = _euler_rates(sincos, s.ang_vel)
    rpy_ddot = tuple(
        p.rpy_coef[i] * rpy[i] + p.rpy_rate_coef[i] * rpy_dot[i] + p.rpy_cmd_coef[i] * cmd[i] for i in range(3)
    )
    ang_acc = ln.add(_ang_acc(sincos, rpy_dot, rpy_ddot), ln.matvec(p.J_inv, ln.matvec_t(rot, s.torque)))
    collective = p.thrust_offset[0] + p.thrust_gain[0] * thrust
    force = tuple(rot[i][2] * collective + s.force[i] for i in range(3))
    return rot, force, ang_acc


def _acc(p: object, force: Vec) -> Vec:
    return tuple(p.gravity[i] + force[i] / p.mass[0] for i in range(3))


def so_rpy(s: SimState, cmd: Vec, p: object) -> SimStateDeriv:
    """Per-component `sim.dynamics.so_rpy` (cmd: roll, pitch, yaw [rad], collective thrust [N])."""
    _, force, ang_acc = _so_rpy_common(s, cmd, p, cmd[3])
    zeros = tuple(jnp.zeros_like(r) for r in s.rotor_vel)
    return SimStateDeriv(s.vel, s.ang_vel, _acc(p, force), ang_acc, zeros)


def so_rpy_rotor(s: SimState, cmd: Vec, p: object) -> SimStateDeriv:
    """Per-component `sim.dynamics.so_rpy_rotor`."""
    thrust = s.rotor_vel[0]
    _, force, ang_acc = _so_rpy_common(s, cmd, p, thrust)
    thrust_dot = p.thrust_lag_coef[0] * (cmd[3] - thrust)
    return SimStateDeriv(s.vel, s.ang_vel, _acc(p, force), ang_acc, (thrust_dot,) * len(s.rotor_vel))


def so_rpy_rotor_drag(s: SimState, cmd: Vec, p: object) -> SimStateDeriv:
    """Per-component `sim.dynamics.so_rpy_rotor_drag`."""
    thrust = s.rotor_vel[0]
    rot, force, ang_acc = _so_rpy_common(s, cmd, p, thrust)
    force = ln.add(force, _body_drag(rot, p.drag_matrix, s.vel))
    thrust_dot = p.thrust_lag_coef[0] * (cmd[3] - thrust)
    return SimStateDeriv(s.vel, s.ang_vel, _acc(p, force), ang_acc, (thrust_dot,) * len(s.rotor_vel))


DYNAMICS = {
    Dynamics.first_principles: first_principles,
    Dynamics.so_rpy: so_rpy,
    Dynamics.so_rpy_rotor: so_rpy_rotor,
    Dynamics.so_rpy_rotor_drag: so_rpy_rotor_drag,
}


# Integrators (sim/integration.py) -----------------------------------------------------------------


def apply_deriv(s: SimState, d: SimStateDeriv, dt: float | jax.Array) -> SimState:
    """Per-component `sim.integration.apply_deriv`: U(s, d, dt)."""
    return s.replace(
        pos=ln.axpy(s.pos, dt, d.vel),
        quat=_rotate_body(s.quat, ln.scale(dt, d.ang_vel)),
        vel=ln.axpy(s.vel, dt, d.acc),
        ang_vel=ln.axpy(s.ang_vel, dt, d.ang_acc),
        rotor_vel=ln.axpy(s.rotor_vel, dt, d.rotor_acc),
    )


def integrate_euler(s: SimState, deriv_fn: Callable, dt: float) -> SimState:
    """Per-component `sim.integration.integrate_euler`."""
    return apply_deriv(s, deriv_fn(s), dt)


def integrate_symplectic_euler(s: SimState, deriv_fn: Callable, dt: float) -> SimState:
    """Per-component `sim.integration.integrate_symplectic_euler`."""
    d = deriv_fn(s)
    vel = ln.axpy(s.vel, dt, d.acc)
    ang_vel = ln.axpy(s.ang_vel, dt, d.ang_acc)
    return s.replace(
        pos=ln.axpy(s.pos, dt, vel),
        quat=_rotate_body(s.quat, ln.scale(dt, ang_vel)),
        vel=vel,
        ang_vel=ang_vel,
        rotor_vel=ln.axpy(s.rotor_vel, dt, d.rotor_acc),
    )


def _dexpinv(rotvec: Vec, ang_vel: Vec) -> Vec:
    c = ln.cross(rotvec, ang_vel)
    cc = ln.cross(rotvec, c)
    return tuple(ang_vel[i] + 0.5 * c[i] + cc[i] / 12.0 for i in range(3))


def integrate_rk4(s: SimState, deriv_fn: Callable, dt: float) -> SimState:
    """`sim.integration.integrate_rk4` with its four stages as one loop.

    The kernel then holds one copy of the dynamics instead of four, which Triton compiles several
    times faster. Stage i evaluates f at x_i (x_1 = s exactly), maps its body rate by
    dexpinv(c_i dt k_{i-1}.ang_vel) with c = (0, 1/2, 1/2, 1) (the identity for i = 1), adds it
    with weight (1, 2, 2, 1) / 6 and forms the next stage's point x_{i+1} = U(s, k_i, c_{i+1} dt).
    """
    dtype = s.pos[0].dtype

    def stage(i: jax.Array, carry: tuple) -> tuple:
        x, prev, total = carry
        # Arithmetic on 0/1 flags, not `where`: Triton does not lower a select of scalars here.
        first, last, third = ((i == j).astype(dtype) for j in (0, 3, 2))
        h = dt * (0.5 - 0.5 * first + 0.5 * last)
        k = deriv_fn(x)
        k = k.replace(ang_vel=_dexpinv(ln.scale(h, prev.ang_vel), k.ang_vel))
        weight = (2.0 - first - last) / 6.0
        total = jax.tree.map(lambda acc, v: acc + weight * v, total, k)
        return apply_deriv(s, k, dt * (0.5 + 0.5 * third)), k, total

    def zeros(v: Vec) -> Vec:
        return tuple(jnp.zeros_like(c) for c in v)

    zero = SimStateDeriv(zeros(s.vel), zeros(s.ang_vel), zeros(s.vel), zeros(s.ang_vel), zeros(s.rotor_vel))
    _, _, avg = jax.lax.fori_loop(0, 4, stage, (s, zero, zero))
    return apply_deriv(s, avg, dt)


INTEGRATORS = {
    Integrator.euler: integrate_euler,
    Integrator.symplectic_euler: integrate_symplectic_euler,
    Integrator.rk4: integrate_rk4,
}


# Mellinger controller (sim/control/mellinger.py) --------------------------------------------------


def state2attitude(
    pos: Vec, quat: Vec, vel: Vec, cmd: Vec, pos_err_i: Vec, *, params: MellingerParams, ctrl_freq: float
) -> tuple[Vec, Vec]:
    """Per-component `sim.control.mellinger.state2attitude`: (roll, pitch, yaw, thrust), new integral."""
    g, dt = params, 1.0 / ctrl_freq
    e_p = tuple(cmd[i] - pos[i] for i in range(3))
    e_v = tuple(cmd[3 + i] - vel[i] for i in range(3))
    lim = g.pos_integral_limit
    pos_err_i = tuple(jnp.clip(pos_err_i[i] + e_p[i] * dt, -lim[i], lim[i]) for i in range(3))
    force = tuple(
        g.mass * (cmd[6 + i] - g.gravity[i]) + g.kp[i] * e_p[i] + g.kd[i] * e_v[i] + g.ki[i] * pos_err_i[i]
        for i in range(3)
    )
    yaw = cmd[9]
    z_d = ln.unit(force)
    sin_yaw, cos_yaw = fastmath.sincos(yaw)
    x_c = (cos_yaw, sin_yaw, jnp.zeros_like(yaw))
    y_d = ln.unit(ln.cross(z_d, x_c))
    x_d = ln.cross(y_d, z_d)
    # matrix_to_euler of the matrix with columns x_d, y_d, z_d
    roll = fastmath.atan2(y_d[2], z_d[2])
    pitch = fastmath.asin(jnp.clip(-x_d[2], -1.0, 1.0))
    yaw_out = fastmath.atan2(x_d[1], x_d[0])
    rot = quat_to_matrix(quat)
    thrust = g.thrust_scale * ln.vsum([force[i] * rot[i][2] for i in range(3)])
    return (roll, pitch, yaw_out, thrust), pos_err_i


def attitude2force_torque(
    quat: Vec, ang_vel: Vec, cmd: Vec, r_int: Vec, prev_w: Vec, prev_w_des: Vec, w_des: Vec,
    *, params: MellingerParams, ctrl_freq: float,
) -> tuple[Vec, Vec]:  # fmt: skip
    """Per-component `sim.control.mellinger.attitude2force_torque`: (thrust, torques), new integral."""
    g, dt = params, 1.0 / ctrl_freq
    thrust = cmd[3]
    rot = quat_to_matrix(quat)
    rd = _euler_to_matrix(cmd[:3])
    re = tuple(tuple(sum(rd[k][i] * rot[k][j] for k in range(3)) for j in range(3)) for i in range(3))
    e_r = (re[2][1] - re[1][2], re[0][2] - re[2][0], re[1][0] - re[0][1])
    e_w = tuple(w_des[i] - ang_vel[i] for i in range(3))
    mask = (1.0, 1.0, 0.0)
    delta = tuple(((w_des[i] - prev_w_des[i]) - (ang_vel[i] - prev_w[i])) / dt * mask[i] for i in range(3))
    lim = g.att_integral_limit
    r_int = tuple(jnp.clip(r_int[i] - e_r[i] * dt, -lim[i], lim[i]) for i in range(3))
    tau = tuple(
        -g.kR[i] * e_r[i] + g.kw[i] * e_w[i] + g.ki_m[i] * r_int[i] + g.kd_omega[i] * delta[i] for i in range(3)
    )
    tau = tuple(jnp.clip(tau[i], -g.torque_pwm_max[i], g.torque_pwm_max[i]) for i in range(3))
    tau = tuple(jnp.where(thrust > 0, t, 0.0) for t in tau)
    base = thrust / 4 * g.pwm_max / g.thrust_max
    half = (0.5, 0.5, 1.0)
    pwm = tuple(base + m for m in ln.mix_rows(tuple(tau[i] * half[i] for i in range(3))))
    all_zero = (pwm[0] == 0) & (pwm[1] == 0) & (pwm[2] == 0) & (pwm[3] == 0)
    pwm = tuple(jnp.where(all_zero, x, jnp.clip(x, g.pwm_min, g.pwm_max)) for x in pwm)
    motor_force = tuple(x * g.thrust_max / g.pwm_max for x in pwm)
    arm, kappa = g.arm_length, g.yaw_torque_per_thrust
    ft = (
        ln.vsum(motor_force),
        arm * ln.mix(0, motor_force),
        arm * ln.mix(1, motor_force),
        kappa * ln.mix(2, motor_force),
    )
    return ft, r_int


def force_torque2rotor_vel(ft: Vec, *, params: MellingerParams) -> Vec:
    """Per-component `sim.control.mellinger.force_torque2rotor_vel`: thrust and torques -> rotor speeds [RPM]."""
    g, thrust = params, ft[0]
    scaled = (ft[1] / g.arm_length, ft[2] / g.arm_length, ft[3] / g.yaw_torque_per_thrust)
    motor_force = tuple((thrust + m) / 4.0 for m in ln.mix_rows(scaled))
    motor_force = tuple(jnp.where(thrust == 0, 0.0, jnp.clip(f, g.thrust_min, g.thrust_max)) for f in motor_force)
    k0, k1, k2 = g.thrust_coef
    return tuple((-k1 + jnp.sqrt(jnp.maximum(k1 * k1 - 4 * k2 * (k0 - f), 0.0))) / (2 * k2) for f in motor_force)


# The kit the built-in stages run on (sim/stages.py) ----------------------------------------------


def _select(due: jax.Array | None, new: Vec | jax.Array, old: Vec | jax.Array) -> Vec | jax.Array:
    if due is None:
        return new
    if isinstance(new, tuple):
        return tuple(jnp.where(due, a, b) for a, b in zip(new, old, strict=True))
    return jnp.where(due, new, old)


def _where(cond: jax.Array, new: float | jax.Array, old: Vec) -> Vec:
    return tuple(jnp.where(cond, new, x) for x in old)


def _put(v: Vec, i: int, x: jax.Array) -> Vec:
    return (*v[:i], x, *v[i + 1 :])


def _clip(v: Vec, lo: jax.Array, hi: jax.Array) -> Vec:
    return tuple(jnp.clip(x, lo, hi) for x in v)


#: `sim.stages.ArrayKit` on tuples of per-drone lanes. `any_due` takes `max`, which Triton lowers
#: where it does not lower `any`.
SOA = ArrayKit(
    take=lambda v, a, b: tuple(v[a:b]),
    component=lambda v, i: v[i],
    put=_put,
    scalar=lambda x: x[0],
    select=_select,
    where=_where,
    clip=_clip,
    any_due=lambda due: jnp.max(due.astype(jnp.int32)) > 0,
    dynamics=lambda model: model.lane_fn(),
    integrators=INTEGRATORS,
    state2attitude=state2attitude,
    body_rate2attitude=mellinger.body_rate2attitude.lanes,
    attitude2force_torque=attitude2force_torque,
    force_torque2rotor_vel=force_torque2rotor_vel,
)


def soa_stages(stages: tuple[StageFn, ...]) -> tuple[StageFn, ...] | None:
    """The struct-of-arrays twins of `stages`, or None if any stage is not a built-in one."""
    out = [twin(stage, SOA) for stage in stages]
    return None if any(stage is None for stage in out) else tuple(out)


__all__ = ["SOA", "soa_stages"]
