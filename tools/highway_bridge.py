#!/usr/bin/env python3
"""Bridge from the real HighwayEnv to the spikedrive daemon.

Runs `highway-v0` from PyPI (highway-env 1.12.1) with a grayscale bird's-eye view and a LiDAR sized like
the model's sensors, publishes every observation as spikedrive's `SensorFrame` over iceoryx2's Python
bindings (a ctypes mirror of `runtime/ipc/src/frame.rs`: same type name, size and alignment, which is all
iceoryx2 checks, plus the field offsets pinned by the Rust unit tests), waits for the daemon's decision
and applies its action with `env.step`. One frame per policy step, so every decision steers the car.
Prints one JSON summary line on stdout.

The LiDAR pseudo-image (spikedrive's own sensor, docs/highway-v0.md section 10.4) is drawn here from the
HighwayEnv LiDAR scan by sampling each ray every 1/8 cell rather than by the exact grid traversal of the
Rust sensor, so a cell a ray only grazes can differ; the values follow the same rule (hit value
0.1 + 0.9 * clip((v_rel + 30) / 60, 0, 1), 0.98 per cell of shadow, ego footprint speed / 40, max wins).

Usage: highway_bridge.py --model DIR [--service-prefix P] [--frames N] [--seed S] [--duration SEC]
Needs: pip install highway-env==1.12.1 iceoryx2==0.10.0 (scripts/setup-python.sh).
"""

import argparse
import ctypes
import json
import math
import os
import sys
import time

import numpy as np

# --- the frame and decision layouts (runtime/ipc/src/frame.rs, decision.rs) ---------------------------

FRAME_MAGIC = int.from_bytes(b"SPKFRAME", "little")
FRAME_VERSION = 1
DECISION_MAGIC = int.from_bytes(b"SPKDECSN", "little")
DECISION_VERSION = 1
BEV_CAPACITY = 128 * 128
PSEUDO_CAPACITY = 150 * 150
LIDAR_CAPACITY = 800
ACTIONS = 5
STATUS_OK = 0


class SensorGeometry(ctypes.Structure):
    _fields_ = [
        ("bev_width", ctypes.c_uint32),
        ("bev_height", ctypes.c_uint32),
        ("pseudo_width", ctypes.c_uint32),
        ("pseudo_height", ctypes.c_uint32),
        ("lidar_cells", ctypes.c_uint32),
        ("bev_scaling", ctypes.c_float),
        ("pseudo_cell", ctypes.c_float),
        ("lidar_range", ctypes.c_float),
    ]


class FrameHeader(ctypes.Structure):
    _fields_ = [
        ("magic", ctypes.c_uint64),
        ("version", ctypes.c_uint32),
        ("episode", ctypes.c_uint32),
        ("stream_id", ctypes.c_uint64),
        ("frame_id", ctypes.c_uint64),
        ("sim_substep", ctypes.c_uint64),
        ("capture_ns", ctypes.c_uint64),
        ("publish_ns", ctypes.c_uint64),
        ("geometry", SensorGeometry),
    ]


class EgoKinematics(ctypes.Structure):
    _fields_ = [(name, ctypes.c_float) for name in ("x", "y", "vx", "vy", "heading", "speed")]


class SensorFrame(ctypes.Structure):
    _fields_ = [
        ("header", FrameHeader),
        ("kinematics", EgoKinematics),
        ("bev", ctypes.c_uint8 * BEV_CAPACITY),
        ("pseudo", ctypes.c_float * PSEUDO_CAPACITY),
        ("lidar", (ctypes.c_float * 2) * LIDAR_CAPACITY),
    ]

    @staticmethod
    def type_name():
        return "spikedrive::SensorFrame"


class OpTotals(ctypes.Structure):
    _fields_ = [(name, ctypes.c_uint64) for name in ("synaptic_ops", "macs", "neuron_updates", "spikes")]


class Decision(ctypes.Structure):
    _fields_ = [
        ("magic", ctypes.c_uint64),
        ("version", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("stream_id", ctypes.c_uint64),
        ("frame_id", ctypes.c_uint64),
        ("action", ctypes.c_uint32),
        ("reject_reason", ctypes.c_uint32),
        ("skipped_before", ctypes.c_uint64),
        ("q", ctypes.c_float * ACTIONS),
        ("reserved", ctypes.c_uint32),
        ("capture_ns", ctypes.c_uint64),
        ("publish_ns", ctypes.c_uint64),
        ("receive_ns", ctypes.c_uint64),
        ("decide_ns", ctypes.c_uint64),
        ("inference_ns", ctypes.c_uint64),
        ("ops", OpTotals),
    ]

    @staticmethod
    def type_name():
        return "spikedrive::Decision"


def check_layout():
    """The numbers the Rust layout tests pin; a mismatch would be accepted silently by iceoryx2."""
    pinned = [
        (ctypes.sizeof(SensorGeometry), 32),
        (ctypes.sizeof(FrameHeader), 88),
        (FrameHeader.geometry.offset, 56),
        (SensorFrame.kinematics.offset, 88),
        (SensorFrame.bev.offset, 112),
        (SensorFrame.pseudo.offset, 112 + BEV_CAPACITY),
        (SensorFrame.lidar.offset, 112 + BEV_CAPACITY + 4 * PSEUDO_CAPACITY),
        (ctypes.sizeof(SensorFrame), 112 + BEV_CAPACITY + 4 * PSEUDO_CAPACITY + 8 * LIDAR_CAPACITY),
        (ctypes.alignment(SensorFrame), 8),
        (Decision.q.offset, 48),
        (Decision.capture_ns.offset, 72),
        (Decision.ops.offset, 112),
        (ctypes.sizeof(Decision), 144),
    ]
    for got, want in pinned:
        if got != want:
            raise SystemExit(f"highway_bridge: ctypes layout differs from the Rust frame ({got} != {want})")


# --- service QoS (runtime/ipc/src/services.rs: every participant must open with the same) -------------

FRAME_BUFFER = 2
DECISION_BUFFER = 8
MAX_PUBLISHERS = 2
MAX_SUBSCRIBERS = 4


def pubsub(iox2, node, name, payload, buffer):
    return (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(payload)
        .history_size(0)
        .subscriber_max_buffer_size(buffer)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(True)
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .open_or_create()
    )


def event(iox2, node, name):
    return node.service_builder(iox2.ServiceName.new(name)).event().open_or_create()


# --- sensors --------------------------------------------------------------------------------------------

# highway-v0 simulation frequency (HighwayEnv.default_config); the Rust publisher uses the same rule to
# fit the policy (docs/architecture.md section 2).
HIGHWAY_SIMULATION_FREQUENCY = 15
# Pseudo-image rule (docs/highway-v0.md section 10.4).
HIT_BASE, HIT_SPAN, VELOCITY_OFFSET, VELOCITY_WINDOW = 0.1, 0.9, 30.0, 60.0
SHADOW_DECAY = 0.98
EGO_SPEED_SCALE = 40.0
# Vehicle body (highway_env/vehicle/kinematics.py, Vehicle.LENGTH / WIDTH).
LENGTH, WIDTH = 5.0, 2.0


def pseudo_image(lidar, ego_heading, ego_speed, rows, cols, cell, lidar_range):
    """The pseudo-image [rows, cols] from a normalised (cells, 2) LiDAR scan; see the module doc."""
    grid = np.zeros((rows, cols), dtype=np.float32)
    cells = lidar.shape[0]
    step = cell / 8.0
    for i in range(cells):
        distance = float(lidar[i, 0]) * lidar_range
        if distance >= lidar_range:
            continue
        v_rel = float(lidar[i, 1]) * lidar_range
        value = HIT_BASE + HIT_SPAN * min(max((v_rel + VELOCITY_OFFSET) / VELOCITY_WINDOW, 0.0), 1.0)
        angle = i * 2.0 * math.pi / cells
        t = np.arange(max(distance, 0.0), lidar_range, step)
        r = np.floor(t * math.cos(angle) / cell + rows / 2.0).astype(np.int64)
        c = np.floor(t * math.sin(angle) / cell + cols / 2.0).astype(np.int64)
        inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        if not inside.all():
            stop = int(np.argmin(inside))
            r, c = r[:stop], c[:stop]
        if r.size == 0:
            continue
        flat = r * cols + c
        new_cell = np.concatenate(([True], flat[1:] != flat[:-1]))
        order = np.cumsum(new_cell) - 1
        values = (value * SHADOW_DECAY ** order[new_cell]).astype(np.float32)
        view = grid.reshape(-1)
        idx = flat[new_cell]
        view[idx] = np.maximum(view[idx], values)
    # Ego footprint: cell centres inside the rotated 5 m x 2 m rectangle.
    xs = (np.arange(rows) + 0.5 - rows / 2.0) * cell
    ys = (np.arange(cols) + 0.5 - cols / 2.0) * cell
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    ch, sh = math.cos(ego_heading), math.sin(ego_heading)
    along = gx * ch + gy * sh
    across = -gx * sh + gy * ch
    inside = (np.abs(along) <= LENGTH / 2.0) & (np.abs(across) <= WIDTH / 2.0)
    grid[inside] = np.maximum(grid[inside], min(max(ego_speed / EGO_SPEED_SCALE, 0.0), 1.0))
    return grid


def make_env(gym, sensors, policy_frequency, duration):
    pf = int(policy_frequency)
    if pf != policy_frequency or pf < 1:
        raise SystemExit(f"highway_bridge: policy frequency {policy_frequency} Hz is not a whole number")
    simulation_frequency = -(-HIGHWAY_SIMULATION_FREQUENCY // pf) * pf
    bev = sensors["bev"]
    lidar = sensors["lidar"]
    config = {
        "observation": {
            "type": "TupleObservation",
            "observation_configs": [
                {
                    "type": "GrayscaleObservation",
                    "observation_shape": tuple(bev["size"]),
                    "stack_size": 1,
                    "weights": [0.299, 0.587, 0.114],
                    "scaling": bev["scaling"],
                    "centering_position": [0.5, 0.5],
                },
                {"type": "LidarObservation", "cells": lidar["cells"], "maximum_range": lidar["range"]},
            ],
        },
        "policy_frequency": pf,
        "simulation_frequency": simulation_frequency,
    }
    if duration is not None:
        config["duration"] = duration
    return gym.make("highway-v0", config=config)


# --- the loop --------------------------------------------------------------------------------------------


def percentile(values, q):
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="model folder whose manifest gives the sensor geometry")
    parser.add_argument("--service-prefix", default="spikedrive")
    parser.add_argument("--frames", type=int, default=None, help="stop after N frames (default: one episode)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=None, help="episode length [s] (highway-v0: 40)")
    parser.add_argument("--decision-timeout", type=float, default=5.0, help="seconds to wait per decision")
    parser.add_argument("--wait-daemon", type=float, default=30.0, help="seconds to wait for a daemon")
    args = parser.parse_args()
    check_layout()

    if os.environ.get("SDL_VIDEODRIVER") == "dummy":
        # With the dummy driver HighwayEnv renders all-black grayscale observations (its EnvViewer is
        # disabled; docs/highway-v0.md section 10.1).
        os.environ["SDL_VIDEODRIVER"] = "offscreen"
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers highway-v0)
    import iceoryx2 as iox2

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    with open(os.path.join(args.model, "manifest.json"), encoding="utf-8") as f:
        manifest = json.load(f)
    sensors = manifest["sensors"]
    bev, lidar_geo, pseudo = sensors["bev"], sensors["lidar"], sensors["pseudo"]
    geometry = SensorGeometry(
        bev["size"][0], bev["size"][1], pseudo["size"][0], pseudo["size"][1], lidar_geo["cells"],
        bev["scaling"], pseudo["cell"], lidar_geo["range"],
    )
    env = make_env(gym, sensors, manifest["policy_frequency"], args.duration)

    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    frames_name = f"{args.service_prefix}/frames"
    decisions_name = f"{args.service_prefix}/decisions"
    frame_service = pubsub(iox2, node, frames_name, SensorFrame, FRAME_BUFFER)
    publisher = frame_service.publisher_builder().create()
    notifier = event(iox2, node, frames_name).notifier_builder().create()
    subscriber = pubsub(iox2, node, decisions_name, Decision, DECISION_BUFFER).subscriber_builder().create()
    listener = event(iox2, node, decisions_name).listener_builder().create()

    deadline = time.monotonic() + args.wait_daemon
    while frame_service.dynamic_config.number_of_subscribers == 0:
        if time.monotonic() > deadline:
            raise SystemExit(f"highway_bridge: no daemon subscribed to {frames_name}")
        time.sleep(0.01)

    stream_id = int.from_bytes(os.urandom(8), "little")
    obs, _ = env.reset(seed=args.seed)
    ego = env.unwrapped.vehicle
    summary = {"frames": 0, "decisions": 0, "rejected": 0, "unanswered": 0, "steps": 0}
    latencies, episode_return, done, frame_id = [], 0.0, False, 0
    while not done and (args.frames is None or frame_id < args.frames):
        grey, scan = obs
        sample = publisher.loan_uninit()
        ctypes.memset(sample.payload_ptr, 0, ctypes.sizeof(SensorFrame))
        frame = sample.payload().contents
        h = frame.header
        h.capture_ns = time.monotonic_ns()
        h.magic, h.version, h.geometry = FRAME_MAGIC, FRAME_VERSION, geometry
        h.stream_id, h.frame_id, h.sim_substep = stream_id, frame_id, env.unwrapped.steps
        k = frame.kinematics
        k.x, k.y = float(ego.position[0]), float(ego.position[1])
        k.vx, k.vy = float(ego.velocity[0]), float(ego.velocity[1])
        k.heading, k.speed = float(ego.heading), float(ego.speed)
        n_bev = bev["size"][0] * bev["size"][1]
        np.ctypeslib.as_array(frame.bev)[:n_bev] = np.asarray(grey[-1], dtype=np.uint8).reshape(-1)
        scan = np.asarray(scan, dtype=np.float32)
        np.ctypeslib.as_array(frame.lidar)[: lidar_geo["cells"]] = scan
        grid = pseudo_image(scan, ego.heading, ego.speed, pseudo["size"][0], pseudo["size"][1], pseudo["cell"],
                            lidar_geo["range"])
        np.ctypeslib.as_array(frame.pseudo)[: grid.size] = grid.reshape(-1)
        h.publish_ns = time.monotonic_ns()
        sample.assume_init().send()
        notifier.notify()
        summary["frames"] += 1

        action, wait_until = None, time.monotonic() + args.decision_timeout
        while action is None and time.monotonic() < wait_until:
            listener.timed_wait(iox2.Duration.from_millis(100))
            while True:
                received = subscriber.receive()
                if received is None:
                    break
                d = received.payload().contents
                fields = (d.magic, d.version, d.stream_id, d.frame_id, d.status, d.action, d.capture_ns)
                received.delete()
                magic, version, sid, fid, status, chosen, capture_ns = fields
                if (magic, version, sid, fid) != (DECISION_MAGIC, DECISION_VERSION, stream_id, frame_id):
                    continue
                if status == STATUS_OK and chosen < ACTIONS:
                    summary["decisions"] += 1
                    latencies.append((time.monotonic_ns() - capture_ns) / 1000.0)
                    action = chosen
                else:
                    summary["rejected"] += 1
                    action = 1  # IDLE: the daemon refused this frame
        if action is None:
            summary["unanswered"] += 1
            action = 1
        obs, reward, terminated, truncated, _ = env.step(action)
        episode_return += float(reward)
        summary["steps"] += 1
        done = terminated or truncated
        frame_id += 1

    summary["episode_return"] = episode_return
    summary["episode_done"] = bool(done)
    summary["latency_us"] = {"p50": percentile(latencies, 0.5), "p99": percentile(latencies, 0.99),
                             "max": max(latencies, default=0.0)}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
