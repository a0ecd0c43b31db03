"""Drag validation: pitch (yaw-plane angle of attack) against distance flown for both drag models.

Launches the dart at 10 deg angle of attack at 4, 6 and 8 m/s, integrates 1.5 s of free flight
(mjxdart.physics.flight, RK4, 1 ms), plots the angle of attack against distance for the weathervane model
and for the seed paper's Eq. (1) with the matrix matched at 10 deg, and prints the measured
wavelength and damping ratio. Also prints the range loss of a straight 6 m/s throw over 2.37 m.

Run: python experiments/drag_validation.py  (writes experiments/figures/drag_validation.png)
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mjxdart.physics import board as board_mod  # noqa: E402
from mjxdart.physics import drag, flight  # noqa: E402
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

DT, STEPS = 1e-3, 1500
OUT = pathlib.Path(__file__).resolve().parent / "figures" / "drag_validation.png"


def launch(speed: float, aoa_deg: float) -> flight.DartState:
    a = np.deg2rad(aoa_deg)
    return flight.state_from_tip_velocity(
        flight.DartBody(),
        jnp.array([0.0, 0.0, 1.5]),
        jnp.array([np.cos(a), np.sin(a), 0.0]),
        jnp.array([speed, 0.0, 0.0]),
    )


def yaw_aoa(states: flight.DartState) -> np.ndarray:
    axis = np.asarray(jax.vmap(flight.quat_to_mat)(states.quat)[:, :, 2])
    v = np.asarray(states.vel)
    return np.arcsin(np.clip(np.cross(v / np.linalg.norm(v, axis=1, keepdims=True), axis)[:, 2], -1, 1))


def distance(states: flight.DartState) -> np.ndarray:
    v = np.linalg.norm(np.asarray(states.vel), axis=1)
    return np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])


def wavelength_damping(s: np.ndarray, aoa: np.ndarray) -> tuple[float, float]:
    zc = np.nonzero(np.sign(aoa[1:]) != np.sign(aoa[:-1]))[0]
    if len(zc) < 3:
        return float("nan"), float("nan")
    zs = s[zc] + (s[zc + 1] - s[zc]) * aoa[zc] / (aoa[zc] - aoa[zc + 1])
    peaks = np.array([np.max(np.abs(aoa[zc[i] : zc[i + 1] + 1])) for i in range(len(zc) - 1)])
    delta = 2 * np.mean(np.log(peaks[:-1] / peaks[1:]))
    return float(2 * np.mean(np.diff(zs))), float(delta / np.sqrt(4 * np.pi**2 + delta**2))


def main() -> None:
    weathervane = drag.WeathervaneDrag()
    models = {"weathervane": weathervane, "Eq. (1), matched at 10 deg": drag.paper_matrix_from_weathervane(weathervane)}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    print(f"{'model':28s} {'speed m/s':>9s} {'wavelength m':>13s} {'damping':>8s}")
    for ax, (name, model) in zip(axes, models.items(), strict=True):
        sim = jax.jit(lambda s0, model=model: flight.flight_series(flight.DartBody(), model, s0, DT, STEPS))
        for speed in (4.0, 6.0, 8.0):
            st = sim(launch(speed, 10.0))
            s, aoa = distance(st), yaw_aoa(st)
            lam, zeta = wavelength_damping(s, aoa)
            print(f"{name:28s} {speed:9.1f} {lam:13.3f} {zeta:8.3f}")
            ax.plot(s, np.degrees(aoa), label=f"{speed:.0f} m/s: lambda {lam:.2f} m, zeta {zeta:.2f}")
        ax.set_title(name)
        ax.set_xlabel("distance flown (m)")
        ax.set_xlim(0, 6)
        ax.axhline(0, color="k", lw=0.5)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("angle of attack (deg)")
    fig.suptitle("Dart weathervaning from a 10 deg launch (James & Potts 2018 measured lambda = 2.16 m)")
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=120)

    board = board_mod.facing_robot([2.37, 0.0, 1.5])
    el = np.deg2rad(15.0)
    v = 6.0 * jnp.array([np.cos(el), 0.0, np.sin(el)])
    s0 = flight.state_from_tip_velocity(flight.DartBody(), jnp.array([0.0, 0.0, 1.5]), v, v)
    vac = flight.simulate_flight(flight.DartBody(), drag.no_drag(), board, s0)
    for name, model in [("weathervane", weathervane), ("textbook Eq. (1)", drag.paper_textbook_matrix())]:
        r = flight.simulate_flight(flight.DartBody(), model, board, s0)
        print(
            f"range loss vs vacuum, 6 m/s at 15 deg over 2.37 m, {name}: hit "
            f"{(float(vac.hit_world[2] - r.hit_world[2])) * 100:.2f} cm lower"
        )
    print(f"figure: {OUT}")


if __name__ == "__main__":
    main()
