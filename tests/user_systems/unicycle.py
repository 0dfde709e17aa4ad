"""A third system, defined outside the package: a unicycle with a proportional heading controller.

The tests load it as ``tests/user_systems/unicycle.py:build`` (no edit to ``explorer``).

    omega = clip(Kp (psi + Kd d), -omega_max, omega_max)    heading towards the centre line
    x' = x + v cos(theta) dT;  y' = y + v sin(theta) dT;  theta' = theta + omega dT

Tracking errors: V1 = |psi + Kd d|, the heading error the controller steers by; V2 = |d|.
``build``: no scene, samples come from a CSV (``explorer import``); ``build_kart``: the
same on a scene of its own.
"""

from __future__ import annotations

from explorer.systems import System, TrackingError, UnsafeBound
from explorer.systems import expr as E

CONSTANTS = {
    "v": 1.0,  # forward speed (m/s)
    "dT": 0.1,  # control period (s)
    "Kp": 2.0,  # heading gain (1/s)
    "Kd": 1.0,  # lateral offset to heading (rad/m)
    "omega_max": 0.8,  # turn-rate limit (rad/s)
    "half_width": 1.0,  # unsafe beyond |y| > 1 m
}


def build() -> System:
    return _unicycle("unicycle", scene=None)


def build_kart() -> System:
    """The same unicycle as a system with a scene: ``kart``, a two-lane road seen by a
    64x32 camera in one environment (``tests/user_systems/scenes/kart.json``; the tests set
    ``EXPLORER_SCENES`` to that folder)."""
    return _unicycle("kart", scene="kart")


def _unicycle(name: str, scene: str | None) -> System:
    c = CONSTANTS
    x, y, theta = E.Var("x"), E.Var("y"), E.Var("theta")
    d, psi, omega = E.Var("d"), E.Var("psi"), E.Var("omega")
    limit = c["omega_max"] / c["Kp"]  # the saturation acts on the heading error
    turn = E.saturate(psi + c["Kd"] * d, limit, inside=lambda raw: c["Kp"] * raw,
                      above=c["omega_max"], below=-c["omega_max"])
    return System(
        name=name,
        title="Unicycle with a proportional heading controller",
        constants=dict(c),
        control_name="omega",
        control=turn,
        dynamics={
            "x": x + E.cos(theta) * (c["v"] * c["dT"]),
            "y": y + E.sin(theta) * (c["v"] * c["dT"]),
            "theta": theta + omega * c["dT"],
        },
        ground_truth_exprs={"d": -y, "psi": -theta},
        tracking_errors={
            "V1": TrackingError("V1", "|psi + Kd d|", E.fabs(psi + c["Kd"] * d)),
            "V2": TrackingError("V2", "|d|", E.fabs(d)),
        },
        unsafe=(UnsafeBound("y", c["half_width"]),),
        domain={"y": (-0.4, 0.4), "theta": (-0.2, 0.2)},
        x_range=(0.0, 10.0),
        initial_set={"x": (0.0, 0.0), "y": (-0.4, 0.4), "theta": (-0.2, 0.2)},
        partitions=("4x8",),
        scene=scene,
        perception=None,
    )


def not_a_system() -> dict:
    """For the bad-input tests: a function that returns something else."""
    return {"name": "unicycle"}
