"""AgBot corn-row following (CropFollow): skid-steer kinematics + modified Stanley.

Paper Section 6 and Appendix B. The row gap runs along +x with its centre at y = 0;
percept z = (d, psi) = m*(x) = (-y, -theta).

    raw = psi + atan2(K d, v)
    omega = raw / dT                   if |raw| < omega_max dT
          = +omega_max / -omega_max    if raw >= omega_max dT / raw <= -omega_max dT
    x' = x + v cos(theta) dT;  y' = y + v sin(theta) dT;  theta' = theta + omega dT

Unsafe: |y| > 0.228 m (the robot hits the plants) OR |theta| > 30 deg (the CNN becomes
unreliable). The paper prints a conjunction, but its text calls either outcome unsafe, so
this project takes the union (the stronger requirement). Partition domain |y| <= 0.228 m,
|theta| <= 30 deg.
"""

from __future__ import annotations

import math

from explorer.systems import expr as E
from explorer.systems.system import (
    System,
    UnsafeBound,
    lane_ground_truth,
    stanley_tracking_errors,
)

CONSTANTS = {
    "v": 1.0,  # forward speed (m/s)
    "dT": 0.05,  # control period (s)
    "omega_max": 0.5,  # angular velocity limit (rad/s)
    "K": 0.1,  # Stanley gain
    "half_row_gap": 0.228,  # lateral distance to the plants (m)
    "theta_max": math.pi / 6,  # heading beyond which perception is unreliable (rad)
}


def build() -> System:
    c = CONSTANTS
    x, y, theta = E.Var("x"), E.Var("y"), E.Var("theta")
    d, psi, omega = E.Var("d"), E.Var("psi"), E.Var("omega")
    angular_velocity = E.saturate(
        psi + E.atan2(c["K"] * d, c["v"]),
        c["omega_max"] * c["dT"],
        inside=lambda raw: raw / c["dT"],
        above=c["omega_max"],
        below=-c["omega_max"],
    )
    dynamics = {
        "x": x + c["v"] * E.cos(theta) * c["dT"],
        "y": y + c["v"] * E.sin(theta) * c["dT"],
        "theta": theta + omega * c["dT"],
    }
    return System(
        name="agbot",
        title="AgBot corn-row following (skid-steer + modified Stanley)",
        constants=dict(c),
        control_name="omega",
        control=angular_velocity,
        dynamics=dynamics,
        ground_truth_exprs=lane_ground_truth(),
        tracking_errors=stanley_tracking_errors(c["K"], c["v"]),
        unsafe=(UnsafeBound("y", c["half_row_gap"]), UnsafeBound("theta", c["theta_max"])),
        domain={"y": (-0.228, 0.228), "theta": (-math.pi / 6, math.pi / 6)},
        x_range=(0.0, 20.0),
        initial_set={"x": (0.0, 0.0), "y": (-0.228, 0.228), "theta": (-math.pi / 6, math.pi / 6)},
        partitions=("5x5", "10x10", "20x20"),
        scene="agbot",
        perception="agbot",
        test_sets={"all_fields": None},
        study_scales={
            "ci": {"data_partition": "3x3", "partitions": ("2x2", "3x3"), "test_per_cell": 5,
                   "cbmc_timeout": 300.0,
                   "notes": "for the notebook tests: coarse partitions, minutes on 2 cores"},
            "medium": {"notes": "the paper's partitions with a twentieth of its samples"},
        },
        notes="Unsafe set taken as the union of the two outcomes the paper's text names.",
    )
