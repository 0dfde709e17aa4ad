"""GEM e2 lane keeping: kinematic bicycle model + Stanley controller.

Paper Section 3.3 and Appendix A. State (x, y, theta) of the front axle centre; the lane
runs along +x with its centre line at y = 0; percept z = (d, psi) = m*(x) = (-y, -theta).

    delta = clip(psi + atan2(K d, v), -delta_max, delta_max)     (atan2 as the paper's C)
    x' = x + v cos(theta + delta) dT
    y' = y + v sin(theta + delta) dT
    theta' = theta + v sin(delta) / L dT

Unsafe: |y| > W/2 = 2.0 m. Partition domain |y| <= 1.2 m, |theta| <= 15 deg.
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
    "v": 2.8,  # forward speed (m/s)
    "L": 1.75,  # wheel base (m)
    "dT": 0.1,  # control period (s)
    "delta_max": 0.61,  # steering limit (rad)
    "K": 0.45,  # Stanley gain
    "half_lane_width": 2.0,  # W / 2 (m)
}


def build() -> System:
    c = CONSTANTS
    x, y, theta = E.Var("x"), E.Var("y"), E.Var("theta")
    d, psi, delta = E.Var("d"), E.Var("psi"), E.Var("delta")
    steering = E.saturate(
        psi + E.atan2(c["K"] * d, c["v"]),
        c["delta_max"],
        inside=lambda raw: raw,
        above=c["delta_max"],
        below=-c["delta_max"],
    )
    # Constants folded into one factor per equation (v dT, v dT / L): the same mathematics,
    # but one product per equation and no division, which the fixed-point CBMC check pays
    # dearly for (a divider in the SAT formula; measured about 2x on GEM cells).
    dynamics = {
        "x": x + E.cos(theta + delta) * (c["v"] * c["dT"]),
        "y": y + E.sin(theta + delta) * (c["v"] * c["dT"]),
        "theta": theta + E.sin(delta) * (c["v"] * c["dT"] / c["L"]),
    }
    return System(
        name="gem",
        title="GEM e2 lane keeping (kinematic bicycle + Stanley)",
        constants=dict(c),
        control_name="delta",
        control=steering,
        dynamics=dynamics,
        ground_truth_exprs=lane_ground_truth(),
        tracking_errors=stanley_tracking_errors(c["K"], c["v"]),
        unsafe=(UnsafeBound("y", c["half_lane_width"]),),
        domain={"y": (-1.2, 1.2), "theta": (-math.pi / 12, math.pi / 12)},
        x_range=(0.0, 40.0),
        initial_set={"x": (0.0, 0.0), "y": (-1.2, 1.2), "theta": (-math.pi / 12, math.pi / 12)},
        partitions=("8x5", "8x10", "8x20"),
        scene="gem",
        perception="gem",
        test_sets={"all_roads": None, "two_lane": "road=2lane"},  # the paper's two
        # ci: no CBMC, which takes 30-40 CPU s on a GEM cell (coarser cells longer): the
        # tiny scale checks one. ci and tiny test wiring: few test images per cell and set
        # (GEM's 512x256 renders are most of the time these studies take)
        study_scales={"ci": {"cbmc_cells": 0, "test_per_cell": 2,
                             "notes": "for the notebook tests: one partition, no CBMC"},
                      "tiny": {"test_per_cell": 3},
                      "medium": {"train_per_cell": 25, "test_per_cell": 25,
                                 "notes": "the paper's partitions with a twelfth of its "
                                          "samples"}},
        notes="Unsafe set and constants from the paper's Section 5 and Appendix A.",
    )
