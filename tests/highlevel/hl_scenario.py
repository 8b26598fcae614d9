"""The fixed high-level scenario shared by the state-map and prompt goldens."""

import numpy as np

ORIGIN = (-240, -240)
ROBOT = (18.0, -38.0, 90.0)
TARGET = (120.0, 60.0)
START = (-60.0, -40.0)
PATH = [(-60.0, -40.0, 0.0), (-44.0, -40.0, 0.0), (-28.0, -40.0, 0.0), (-28.0, -40.0, 90.0),
        (-28.0, -24.0, 90.0), (-28.0, -24.0, 0.0), (4.0, -24.0, 0.0), (4.0, -24.0, 270.0),
        (4.0, -38.0, 270.0), (4.0, -38.0, 0.0), (18.0, -38.0, 0.0), (18.0, -38.0, 90.0)]
WAYPOINTS = [(0.0, 20.0), (40.4, -79.6)]


def scenario_map() -> np.ndarray:
    g = np.full((481, 481), -1, np.int8)
    g[200:300, 150:350] = 0  # x in [-40, 59], y in [-90, 109] free
    g[250:255, 210:300] = 1  # wall x in [10, 14], y in [-30, 59]
    g[100:110, 100:400] = 1  # a long wall in the west
    g[180:200, 190:196] = 0  # a free corridor
    g[400, 400] = 1  # single cell near the north-east corner
    return g


def kwargs():
    return dict(robot=ROBOT, target=TARGET, start=START, trajectory=PATH, waypoints=WAYPOINTS)
