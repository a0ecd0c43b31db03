"""Dart aerodynamics: the seed paper's Eq. (1) and a physically parametrised weathervane model.

Conventions (the same as MuJoCo's):
  * The dart frame D has its origin at the dart's centre of mass and +z along the dart, toward the
    tip.
  * A spatial velocity is ordered [angular; linear]: V = [w_x, w_y, w_z, v_x, v_y, v_z] (rad/s, m/s),
    here the velocity of D relative to the (still) air, expressed in D.
  * A dart-frame wrench is ordered the same way: f = [tau_x, tau_y, tau_z, F_x, F_y, F_z] (N m, N),
    torque about the COM.
  * `mjx.Data.xfrc_applied[body]` is the other way round: a WORLD-frame [force; torque] at the body's
    COM. `xfrc_applied_world` converts.

Eq. (1) of the seed paper:  f = A_drag (sgn(V) * V^2)   (element-wise signed square, A 6x6).

The weathervane model (`WeathervaneDrag`) is small-angle missile aerodynamics for a finned dart:
  * axial drag       F_z = -q_s C_A S v_z            with q_s = 1/2 rho |v|     (N per m/s)
  * normal force     F_n = -q_s (S C_N_alpha) v_perp(cp)   acting at the centre of pressure, a
    distance l behind the COM; v_perp(cp) is the cross-flow velocity of the CP, v_perp + w x r_cp.
    For a small angle of attack alpha, |F_n| = 1/2 rho |v|^2 S C_N_alpha alpha: LINEAR in alpha, so the
    restoring torque is l |F_n| ~ alpha, and the pitch motion is a damped oscillator whose wavelength
    lambda = 2 pi sqrt(2 I / (rho S C_N_alpha l)) does not depend on speed (James & Potts 2018 measured
    2.16 m). The w x r_cp part gives the pitch damping (the flights' cross-flow from rotation).
  * roll damping     tau_z = -q_s (S C_N_alpha) r_roll^2 w_z, the same flights seen at radius r_roll.

Default numbers (derivation; inputs from the project's dart-physics facts):
  * rho = 1.2 kg/m^3 (room air).
  * S C_N_alpha = 1.8e-3 m^2/rad: flight planform of a standard 4-panel flight ~1.2e-3 m^2 at a
    low-aspect-ratio normal-force slope ~1.5/rad (facts: planform S C_N_alpha ~ 1.8e-3).
  * l = 0.07 m: the flights' centroid sits 105-145 mm from the tip, the COM 54 mm from it.
  * C_A S = 1.55e-4 m^2: barrel frontal area pi (3.5 mm)^2 = 3.85e-5 m^2 at C_d 0.8, plus laminar
    skin friction on ~1e-2 m^2 of flight surface (Re ~ 1.4e4, C_f = 1.328/sqrt(Re) ~ 0.011), plus
    ~1.4e-5 m^2 of flight edges at C_d 1.
  * r_roll = 0.015 m, half the flight's panel width.
  With I = 1.1e-5 kg m^2 these give lambda ~ 2.4 m and a damping ratio ~ 0.1, and a 6 m/s throw
  decelerates by ~0.15 m/s^2 (a range loss of about a centimetre over 2.37 m, not the tens of cm that
  made the seed paper's darts land low).

Where the paper's Eq. (1) cannot express this model: sgn(V) V^2 acts element-wise, so a cross-flow
v_perp = |v| sin(alpha) gives a normal force ~ |v|^2 sin(alpha)|sin(alpha)|: QUADRATIC in alpha with
zero slope at alpha = 0. There is no restoring stiffness to first order; the pitch "oscillation" has an
amplitude-dependent wavelength (in distance flown it is speed-independent only because every term
scales with v^2) and the |v| w damping has no V^2 counterpart. `paper_matrix_from_weathervane` builds
the 6x6 matrix that matches the weathervane normal force at one reference angle of attack, and the
axial drag exactly for aligned flight; it is exact nowhere else.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

_SPEED_EPS = 1e-6  # m/s, keeps |v| differentiable at rest


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class WeathervaneDrag:
    """Small-angle finned-dart aerodynamics (all fields scalars or (3,) arrays, SI units).

    Attributes:
      air_density: rho, kg/m^3.
      axial_area: C_A S, axial drag coefficient times reference area, m^2.
      normal_area: S C_N_alpha, normal-force slope times flight area, m^2/rad.
      cp_offset: l, distance of the centre of pressure behind the COM along -z, m.
      roll_radius: r_roll, effective radius of the flights for roll damping, m.
      wind: air velocity in the world frame, (3,) m/s.
    """

    air_density: jax.Array | float = 1.2
    axial_area: jax.Array | float = 1.55e-4
    normal_area: jax.Array | float = 1.8e-3
    cp_offset: jax.Array | float = 0.07
    roll_radius: jax.Array | float = 0.015
    wind: jax.Array = dataclasses.field(default_factory=lambda: np.zeros(3))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MatrixDrag:
    """The seed paper's Eq. (1): f = A (sgn(V) V^2), A (6, 6) in [angular; linear] order.

    Attributes:
      matrix: A_drag, (6, 6); rows [tau; F] (N m, N), columns [w^2; v^2] ((rad/s)^2, (m/s)^2).
      wind: air velocity in the world frame, (3,) m/s.
    """

    matrix: jax.Array
    wind: jax.Array = dataclasses.field(default_factory=lambda: np.zeros(3))


DragModel = WeathervaneDrag | MatrixDrag


def no_drag() -> MatrixDrag:
    """A drag model that applies nothing (vacuum)."""
    return MatrixDrag(matrix=np.zeros((6, 6)))


def wrench_eq1(matrix: jax.Array, spatial_velocity: jax.Array) -> jax.Array:
    """Eq. (1): dart-frame wrench (6,) [tau; F] = A (sgn(V) * V^2) for V (6,) [w; v]."""
    return matrix @ (jnp.sign(spatial_velocity) * spatial_velocity**2)


def wrench_weathervane(p: WeathervaneDrag, spatial_velocity: jax.Array) -> jax.Array:
    """Weathervane model: dart-frame wrench (6,) [tau; F] about the COM for V (6,) [w; v]."""
    w, v = spatial_velocity[:3], spatial_velocity[3:]
    speed = jnp.sqrt(jnp.sum(v**2) + _SPEED_EPS**2)
    q_s = 0.5 * p.air_density * speed  # N s/m per m^2 of area
    r_cp = jnp.array([0.0, 0.0, -1.0]) * p.cp_offset
    v_cp = v + jnp.cross(w, r_cp)
    normal = -q_s * p.normal_area * v_cp.at[2].set(0.0)
    axial = -q_s * p.axial_area * v[2]
    force = normal.at[2].set(axial)
    torque = jnp.cross(r_cp, normal)
    roll = -q_s * p.normal_area * p.roll_radius**2 * w[2]
    torque = torque.at[2].add(roll)
    return jnp.concatenate([torque, force])


def wrench(model: DragModel, spatial_velocity: jax.Array) -> jax.Array:
    """Dart-frame wrench (6,) [tau; F] of either model for the air-relative V (6,) [w; v]."""
    if isinstance(model, MatrixDrag):
        return wrench_eq1(model.matrix, spatial_velocity)
    return wrench_weathervane(model, spatial_velocity)


def dart_spatial_velocity(
    model: DragModel, rot: jax.Array, lin_vel_world: jax.Array, ang_vel_body: jax.Array
) -> jax.Array:
    """Air-relative spatial velocity (6,) [w; v] in the dart frame.

    Args:
      model: drag model (for its wind).
      rot: (3, 3) dart-to-world rotation (mjx.Data.xmat of the dart).
      lin_vel_world: (3,) COM velocity in the world frame, m/s (free-joint qvel[0:3]).
      ang_vel_body: (3,) angular velocity in the dart frame, rad/s (free-joint qvel[3:6]).
    """
    v_body = rot.T @ (lin_vel_world - model.wind)
    return jnp.concatenate([ang_vel_body, v_body])


def wrench_world(
    model: DragModel, rot: jax.Array, lin_vel_world: jax.Array, ang_vel_body: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(force (3,) N, torque (3,) N m), both in the world frame, at the COM."""
    f = wrench(model, dart_spatial_velocity(model, rot, lin_vel_world, ang_vel_body))
    return rot @ f[3:], rot @ f[:3]


def xfrc_applied_world(
    model: DragModel, rot: jax.Array, lin_vel_world: jax.Array, ang_vel_body: jax.Array
) -> jax.Array:
    """The drag as an `xfrc_applied` row (6,): WORLD-frame [force; torque] at the COM."""
    force, torque = wrench_world(model, rot, lin_vel_world, ang_vel_body)
    return jnp.concatenate([force, torque])


def apply_to_data(model: DragModel, d, dart_body: int, dart_qpos: int, dart_dof: int):
    """Returns mjx.Data `d` with the dart's drag written to xfrc_applied[dart_body] (call before step).

    The attitude comes from the free joint's qpos quaternion (d.xmat lags qpos by one step after
    mjx.step); the free joint's qvel is [linear (world), angular (body)].
    """
    q = d.qpos[dart_qpos + 3 : dart_qpos + 7]
    rot = _quat_to_mat(q / jnp.linalg.norm(q))
    qv = d.qvel[dart_dof : dart_dof + 6]
    row = xfrc_applied_world(model, rot, qv[:3], qv[3:])
    return d.replace(xfrc_applied=d.xfrc_applied.at[dart_body].set(row))


def _quat_to_mat(q: jax.Array) -> jax.Array:
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def paper_matrix_from_weathervane(p: WeathervaneDrag, alpha_ref: float = np.deg2rad(10.0)) -> MatrixDrag:
    """Eq. (1) matrix matching `p`'s normal force at angle of attack alpha_ref and its aligned axial drag.

    sgn(v) v^2 rows: F_x = -k_n v_x|v_x|, F_y = -k_n v_y|v_y|, F_z = -k_a v_z|v_z|; the normal force
    acts at the CP, so tau_x = l F_y and tau_y = -l F_x; roll and pitch-rate damping rows are zero
    (|v| w has no V^2 counterpart). k_n = rho S C_N_alpha alpha_ref / (2 sin^2 alpha_ref) makes
    k_n (|v| sin alpha_ref)^2 equal 1/2 rho |v|^2 S C_N_alpha alpha_ref.
    """
    rho = float(p.air_density)
    k_a = 0.5 * rho * float(p.axial_area)
    k_n = 0.5 * rho * float(p.normal_area) * alpha_ref / np.sin(alpha_ref) ** 2
    l = float(p.cp_offset)
    A = np.zeros((6, 6))
    A[3, 3] = -k_n  # F_x from v_x
    A[4, 4] = -k_n  # F_y from v_y
    A[5, 5] = -k_a  # F_z from v_z
    A[0, 4] = -l * k_n  # tau_x = l F_y
    A[1, 3] = l * k_n  # tau_y = -l F_x
    return MatrixDrag(matrix=A, wind=np.asarray(p.wind))


def paper_textbook_matrix(air_density: float = 1.2) -> MatrixDrag:
    """A diagonal Eq. (1) matrix estimated the way the seed paper describes (its numbers are unpublished).

    Frontal areas along each dart axis times textbook shape coefficients: side-on, the 145 mm x 7 mm
    body (C_d 1.2, cylinder in cross-flow) plus 1.2e-3 m^2 of flight (C_d 1.28, flat plate); end-on,
    the barrel disc (C_d 0.8); rotation rows from the flights (area 1.2e-3 m^2 at ~55 mm lever,
    C_d 1.28, force ~ (w r)^2 acting at r). This is the order of magnitude the paper's model had, with
    its side drag ~100x the axial, i.e. a dart that yaws loses range fast.
    """
    q = 0.5 * air_density
    side = q * (1.2 * 0.145 * 0.007 + 1.28 * 1.2e-3)
    axial = q * 0.8 * np.pi * 0.0035**2
    r = 0.055
    rot = q * 1.28 * 1.2e-3 * r**3
    A = -np.diag([rot, rot, 0.0, side, side, axial])
    return MatrixDrag(matrix=A)


def drag_power(model: DragModel, spatial_velocity: jax.Array) -> jax.Array:
    """Power (W) the drag does on the dart, wrench . V (both dart frame); <= 0 for a passive model."""
    return jnp.dot(wrench(model, spatial_velocity), spatial_velocity)


def from_plan(d: dict) -> DragModel:
    """The drag model a validated plan dict names (`drag.model`, `drag.parameters`), float64 host arrays.
    Raises ValueError naming the field for an unknown model or a parameter out of range."""
    spec = d.get("drag") or {}
    name, params = spec.get("model"), dict(spec.get("parameters") or {})
    models = {"WeathervaneDrag": WeathervaneDrag, "MatrixDrag": MatrixDrag}
    if name not in models:
        raise ValueError(f"drag.model: {name!r}, allowed {', '.join(models)}")
    fields = {f.name for f in dataclasses.fields(models[name])}
    unknown = sorted(set(params) - fields)
    if unknown:
        raise ValueError(f"drag.parameters: unknown {unknown} for {name}, allowed {sorted(fields)}")
    out = {}
    for k, v in params.items():
        shape = (3,) if k == "wind" else (6, 6) if k == "matrix" else ()
        try:
            a = np.asarray(v)
            numeric = a.dtype.kind in "iuf"
            a = a.astype(np.float64) if numeric else a
        except (TypeError, ValueError):
            numeric = False
        if not numeric or a.shape != shape or not np.all(np.isfinite(a)):
            raise ValueError(f"drag.parameters.{k}: {v!r}, allowed finite numbers of shape {shape}")
        if name == "WeathervaneDrag" and k != "wind" and not (a > 0 if k != "cp_offset" else a >= 0):
            raise ValueError(f"drag.parameters.{k}: {v!r}, allowed a positive number")
        out[k] = a
    return models[name](**out)
