#!/usr/bin/env python3
"""Generate the sensor stress scenes of `sensor_scenes.json` / `sensor_scenes_*.npy` with the real HighwayEnv.

Each scene starts from `reset(seed)` of highway-v0 and then replaces the traffic by vehicles placed around
the ego with chosen headings (quarter turns, just under/over the 2-degree no-rotation threshold, random),
random crashed flags and speeds, so that rotation, crashed colours and LiDAR sectors are all exercised.
Every observer is then built with `observation_factory` on that same state and `observe()` is recorded.

Run with highway-env 1.12.1 / pygame-ce 2.5.8 (scripts/setup-python.sh):
    SDL_VIDEODRIVER=offscreen python make_sensor_reference.py --outdir highway/tests/data
"""
import argparse
import json
import math
import os

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import numpy as np  # noqa: E402
import gymnasium as gym  # noqa: E402
import highway_env  # noqa: E402,F401
from highway_env.envs.common.observation import observation_factory  # noqa: E402

DEG = math.pi / 180
# Headings that hit the special cases of VehicleGraphics / pygame-ce rotate.
SPECIAL_HEADINGS = [0.0, 2 * DEG, 2 * DEG + 1e-9, -2 * DEG - 1e-9, 1.9 * DEG, math.pi / 2, -math.pi / 2,
                    math.pi, -math.pi, 3 * math.pi / 2, 2 * math.pi + 0.3, 45 * DEG, -30 * DEG, 0.1, -0.17723607499130828]

GRAY = {
    "paper": {"observation_shape": (128, 128), "stack_size": 1, "weights": [0.299, 0.587, 0.114],
              "scaling": 2, "centering_position": [0.5, 0.5]},
    # HighwayEnv's fallbacks: scaling 5.5 px/m and centering [0.3, 0.5] from the env config.
    "env_defaults": {"observation_shape": (160, 96), "stack_size": 1, "weights": [0.299, 0.587, 0.114]},
    "doc_example": {"observation_shape": (100, 60), "stack_size": 1, "weights": [0.299, 0.587, 0.114],
                    "scaling": 1.75, "centering_position": [0.5, 0.5]},
    # Coarse views whose sprites degenerate (empty headlights, then empty body rects).
    "s050": {"observation_shape": (64, 32), "stack_size": 1, "weights": [0.299, 0.587, 0.114],
             "scaling": 0.5, "centering_position": [0.5, 0.5]},
    "s025": {"observation_shape": (48, 48), "stack_size": 1, "weights": [0.299, 0.587, 0.114],
             "scaling": 0.25, "centering_position": [0.5, 0.5]},
    "s010": {"observation_shape": (40, 40), "stack_size": 1, "weights": [0.299, 0.587, 0.114],
             "scaling": 0.1, "centering_position": [0.5, 0.5]},
}
LIDAR = {
    "paper": {"cells": 800, "maximum_range": 60},
    "default_raw": {"cells": 16, "normalize": False},
    "seven_30m": {"cells": 7, "maximum_range": 30},
}
KIN = {
    "heading": {"vehicles_count": 5, "features": ["presence", "x", "y", "vx", "vy", "heading"]},
    "wide": {"vehicles_count": 8, "features": ["presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h"],
             "see_behind": True, "clip": False},
}


def place_traffic(u, rng, n):
    """Keep the ego and n IDM vehicles; put the IDM vehicles around the ego with chosen states."""
    ego = u.vehicle
    others = [v for v in u.road.vehicles if v is not ego][:n]
    u.road.vehicles = [ego] + others
    ex, ey = ego.position
    if rng.random() < 0.5:
        ego.heading = float(rng.choice(SPECIAL_HEADINGS))
    ego.speed = float(rng.uniform(0, 35))
    for k, v in enumerate(others):
        v.position = np.array([ex + rng.uniform(-45, 45), rng.uniform(-6, 18)])
        v.heading = float(SPECIAL_HEADINGS[k % len(SPECIAL_HEADINGS)] if k < len(SPECIAL_HEADINGS)
                          else rng.uniform(-math.pi, math.pi))
        v.speed = float(rng.uniform(-5, 35))
        v.crashed = bool(rng.random() < 0.3)


def state(u):
    return [dict(index=i, cls=type(v).__name__, x=float(v.position[0]), y=float(v.position[1]),
                 heading=float(v.heading), speed=float(v.speed), crashed=bool(v.crashed))
            for i, v in enumerate(u.road.vehicles)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--outdir", default=".")
    ap.add_argument("--scenes", type=int, default=12)
    args = ap.parse_args()
    env = gym.make("highway-v0", render_mode="rgb_array")
    rng = np.random.default_rng(2024)
    scenes, gray, lidar = [], {k: [] for k in GRAY}, {k: [] for k in LIDAR}
    for s in range(args.scenes):
        env.reset(seed=s)
        u = env.unwrapped
        place_traffic(u, rng, 20)
        rec = dict(seed=s, vehicles=state(u), kinematics={})
        for name, cfg in GRAY.items():
            obs = observation_factory(u, dict(type="GrayscaleObservation", **cfg)).observe()
            gray[name].append(obs[0].copy())
        for name, cfg in LIDAR.items():
            lidar[name].append(np.asarray(observation_factory(u, dict(type="LidarObservation", **cfg)).observe(),
                                          dtype=np.float32))
        for name, cfg in KIN.items():
            obs = observation_factory(u, dict(type="Kinematics", **cfg)).observe()
            rec["kinematics"][name] = [[float(x) for x in row] for row in obs]
        scenes.append(rec)
    meta = dict(generator="make_sensor_reference.py", highway_env=highway_env.__version__ if hasattr(highway_env, "__version__") else "1.12.1",
                gray=GRAY, lidar=LIDAR, kinematics=KIN)
    with open(os.path.join(args.outdir, "sensor_scenes.json"), "w") as fh:
        json.dump(dict(meta=meta, scenes=scenes), fh)
    for name, frames in gray.items():
        np.save(os.path.join(args.outdir, f"sensor_scenes_gray_{name}.npy"), np.stack(frames).astype(np.uint8))
    for name, scans in lidar.items():
        np.save(os.path.join(args.outdir, f"sensor_scenes_lidar_{name}.npy"), np.stack(scans).astype(np.float32))
    print(f"{len(scenes)} scenes, rotated draws:",
          sum(abs(v["heading"]) > 2 * DEG for sc in scenes for v in sc["vehicles"]),
          "crashed:", sum(v["crashed"] for sc in scenes for v in sc["vehicles"]))


if __name__ == "__main__":
    main()
