"""The 2017 thesis's SLAM scenario, the one home of its numbers for the simulated
experiment (:mod:`calibkit.slam.experiment`) and the rendered sequences
(:mod:`calibkit.synth.sequence`).

The thesis: A. González Isorna, "Localización y mapeo simultáneo en interiores (SLAM)
basado en visión con cámara gran angular", Universidad de Sevilla, 2017.

Its experiment: a tricycle robot, wheelbase 0.4 m, steering 15 deg at 0.3 m/s, control
period Ts = 0.2093 s; 150 steps make one lap of the circle of radius b / tan(15 deg) =
1.49 m about the centre of a 4 m x 10 m room, counter-clockwise from (W/2 + r, L/2)
heading +y; a photo every 10 steps from the start (steps 0, 10, .., 140: 15 photos);
the ceiling 3 m above the upward camera (0.3 m above the floor); the laser 0.22 m from
the optical axis; the room's four ceiling corners as ceilmarks, and one photo (taken
under a table) holding a false ceilmark 0.99 m from corner 0.

World frame: origin at a floor corner, x along the 4 m side, y along the 10 m side, z
up; robot x forward, y left; heading counter-clockwise from world x. Metres, radians.
"""

import math

import numpy as np

THESIS = ("A. González Isorna, Localización y mapeo simultáneo en interiores (SLAM) basado en visión con "
          "cámara gran angular, Universidad de Sevilla, 2017")

ROOM_M = (4.0, 10.0)             # width (world x), length (world y)
CEILING_ABOVE_CAMERA_M = 3.0
CAMERA_Z_M = 0.3                 # the camera above the floor
WHEELBASE_M = 0.4
STEER_DEG = 15.0
STEER_RAD = math.radians(STEER_DEG)
V_MPS = 0.3
TS_S = 0.2093
STEPS = 150
PHOTO_EVERY = 10
LASER_BASELINE_M = 0.22
FALSE_PHOTO = 7                  # 0-based photo index (step 70) of the photo under the table
FALSE_OFFSET_M = (0.7, 0.7)      # the false ceilmark from corner 0: 0.99 m

# What the thesis reports (hand-tuned noise, quadrant association, false ceilmark removed by hand).
THESIS_FIGURES = {"odometry": {"position_rmse_m": 4.6},
                  "slam": {"position_rmse_m": 0.13, "position_std_m": 0.16, "heading_rmse_deg": 3.5,
                           "note": "4 corners, hand-tuned noise, quadrant association, false ceilmark removed by hand"}}


def room_corners(n=4):
    """The first n (1..4) of the room's corners, world (n, 2), m: (0, 0), (W, 0), (W, L), (0, L)."""
    w, l = ROOM_M
    return np.array([[0.0, 0.0], [w, 0.0], [w, l], [0.0, l]])[:n]


def false_ceilmark():
    """The false ceilmark, world (2,), m."""
    return room_corners()[0] + np.asarray(FALSE_OFFSET_M)


def start_pose():
    """(x_m, y_m, heading_rad) on the circle about the room's centre, heading +y (the lap turns left)."""
    r = WHEELBASE_M / math.tan(STEER_RAD)
    return np.array([ROOM_M[0] / 2 + r, ROOM_M[1] / 2, math.pi / 2])
