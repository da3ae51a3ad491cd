#!/usr/bin/env python3
"""Bridge from the real HighwayEnv to the spikedrive daemon.

Runs `highway-v0` from PyPI (highway-env 1.12.1) with a grayscale bird's-eye view and a LiDAR sized like
the model's sensors, publishes every observation as spikedrive's `SensorFrame` over iceoryx2's Python
bindings (a ctypes mirror of `runtime/ipc/src/frame.rs`: same type name, size and alignment, which is all
iceoryx2 checks, plus the field offsets pinned by the Rust unit tests), waits for the daemon's decision
and applies its action with `env.step`. One frame per policy step, so every decision steers the car.
Prints one JSON summary line on stdout.

The LiDAR pseudo-image (spikedrive's own sensor, docs/highway-v0.md section 10.4, highway/src/sensors/pseudo.rs) is computed from the
HighwayEnv LiDAR scan exactly as the Rust sensor computes it (class `PseudoImage`); tests/bridge.rs
compares the two cell for cell on scans recorded from the real env.

Modes:
  (default)        --episodes N episodes on seeds --seed, --seed + 1, ... through a running daemon, one
                   frame stream per episode whose frame ids are the rate encoder's seeds of
                   `spikedrive eval` (episode_frame_seed below); prints per episode the return, length,
                   crash, mean speed and every action, and the grey this host's HighwayEnv gives the
                   white lane markings (`white_grey`: 254 on the reference build, 255 on others).
  --reference-white  maps the grey 255 of the lane markings to the reference build's 254 before
                   publishing (the only palette entry that depends on the numpy build, docs/highway-v0.md
                   section 10.1), which separates that rounding from everything else.
  --native BIN     also runs `BIN eval --json` on the same model and seeds and prints, per seed, whether
                   the episodes are identical (every action equal, returns within 1e-6) or the first step
                   where the actions differ, and both mean returns (table on stderr, JSON on stdout).
  --record-scans F no daemon: drives one episode on --seed for --frames steps with
                   numpy.random.default_rng(seed) actions and writes one JSON line per observation: the
                   real env's LiDAR scan, the ego's position, heading and speed, and this bridge's
                   pseudo-image at every --geometry.

Usage: highway_bridge.py --model DIR [--service-prefix P] [--seed S] [--episodes N] [--frames N]
       [--duration SEC] [--native SPIKEDRIVE] [--reference-white] | --record-scans FILE --frames N [--geometry RxC:CELL ...]
Needs: pip install highway-env==1.12.1 iceoryx2==0.10.0 (scripts/setup-python.sh).
"""

import argparse
import bisect
import ctypes
import json
import math
import os
import subprocess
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
IDLE = 1  # what a refused or unanswered frame does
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
# GrayscaleObservation's RGB weights (the bridge's config) and the lane markings' grey on the reference
# numpy build (docs/highway-v0.md section 10.1).
GREY_WEIGHTS = [0.299, 0.587, 0.114]
REFERENCE_WHITE = 254
# Stride of the rate encoder's per-episode frame seeds (runtime/engine/src/encoder.rs, episode_frame_seed).
EPISODE_SEED_STRIDE = 0x100000001B3


def episode_frame_seed(seed, step):
    """The rate encoder's seed of decision `step` of the episode on `seed`, as `spikedrive eval` uses it."""
    return (seed * EPISODE_SEED_STRIDE + step) % (1 << 64)


def white_grey(shape):
    """The grey this host's numpy gives a white pixel of a `shape` picture, the way GrayscaleObservation
    converts (`np.dot` over RGB, then truncation to u8)."""
    white = np.full((shape[0], shape[1], 3), 255, dtype=np.uint8)
    return int(np.dot(white, GREY_WEIGHTS).clip(0, 255).astype(np.uint8)[0, 0])


def axis(g, cell_index, d, cell):
    """One axis of the grid traversal: (distance of the next boundary, distance between boundaries, step)."""
    if d > 0.0:
        return (cell_index + 1 - g) * cell / d, cell / d, 1
    if d < 0.0:
        return (cell_index - g) * cell / d, -cell / d, -1
    return math.inf, math.inf, 0


def trace_ray(rows, cols, cell, direction, lidar_range):
    """One ray's cells (grid indices), the distances at which it enters them, and the distance at which
    it leaves the last one: pseudo.rs `RayCells::trace_ray`, step for step in float64."""
    g = (rows / 2.0, cols / 2.0)
    i, j = math.floor(g[0]), math.floor(g[1])
    tx, dtx, sx = axis(g[0], i, direction[0], cell)
    ty, dty, sy = axis(g[1], j, direction[1], cell)
    cells, entries, entry = [], [], 0.0
    while 0 <= i < rows and 0 <= j < cols:
        if min(tx, ty, lidar_range) > entry:
            cells.append(i * cols + j)
            entries.append(entry)
        if min(tx, ty) >= lidar_range:
            return cells, entries, lidar_range
        # Cross the nearer boundary; on a corner the x neighbour comes first (for zero length).
        if tx <= ty:
            entry, tx, i = tx, tx + dtx, i + sx
        else:
            entry, ty, j = ty, ty + dty, j + sy
    return cells, entries, entry


class PseudoImage:
    """spikedrive's LiDAR pseudo-image (highway/src/sensors/pseudo.rs), computed as the Rust sensor does.

    Every ray is traced once through the grid (exact traversal, the same float64 operations in the same
    order); a hit fills its cell and the cells behind it with value * 0.98^k, the decay built by repeated
    multiplication like the Rust table, each product rounded to float32 once, and every cell keeps the
    largest value written to it (max is exact, so the order of the rays does not matter). The ego
    footprint uses the same float64 cell centres and rotation. Ray directions come from `math.cos` and
    `math.sin`, the C library's functions that Rust's `f64::cos`/`sin` call too, so the traced cells are
    the same bit for bit; numpy's own vectorised cos/sin may round differently and are not used. The
    scan's float32 readings are widened to float64 before the multiplication by the range, as in Rust.
    """

    def __init__(self, rows, cols, cell, cells, lidar_range):
        self.rows, self.cols, self.cell, self.range = rows, cols, float(cell), float(lidar_range)
        angle = 2.0 * math.pi / cells
        self.rays = []
        for i in range(cells):
            a = i * angle
            ray_cells, entries, limit = trace_ray(rows, cols, self.cell, (math.cos(a), math.sin(a)), self.range)
            self.rays.append((np.asarray(ray_cells, dtype=np.int64), entries, limit))
        longest = max((len(r[0]) for r in self.rays), default=0)
        decay, v = [], 1.0
        for _ in range(longest):
            decay.append(v)
            v *= SHADOW_DECAY
        self.decay = np.asarray(decay, dtype=np.float64)

    def render(self, scan, ego_heading, ego_speed):
        """The pseudo-image [rows, cols] (float32) of a normalised float32 (cells, 2) scan."""
        grid = np.zeros(self.rows * self.cols, dtype=np.float32)
        for (ray_cells, entries, limit), (reading, v_reading) in zip(self.rays, scan):
            if not reading < np.float32(1.0):
                continue  # empty ray: exactly the range
            distance = max(float(reading) * self.range, 0.0)
            if distance >= limit:
                continue  # beyond the grid (or the range)
            v_rel = float(v_reading) * self.range
            value = HIT_BASE + HIT_SPAN * min(max((v_rel + VELOCITY_OFFSET) / VELOCITY_WINDOW, 0.0), 1.0)
            hit = max(bisect.bisect_right(entries, distance) - 1, 0)
            shadow = ray_cells[hit:]
            values = (value * self.decay[: shadow.size]).astype(np.float32)
            grid[shadow] = np.maximum(grid[shadow], values)
        self.footprint(grid.reshape(self.rows, self.cols), ego_heading, ego_speed)
        return grid.reshape(self.rows, self.cols)

    def footprint(self, grid, heading, speed):
        """Raises the cells whose centre lies in the ego's rotated 5 m x 2 m body to clip(speed/40, 0, 1)."""
        value = np.float32(min(max(speed / EGO_SPEED_SCALE, 0.0), 1.0))
        c, s = math.cos(heading), math.sin(heading)
        x = (np.arange(self.rows) + 0.5 - self.rows / 2.0) * self.cell
        y = (np.arange(self.cols) + 0.5 - self.cols / 2.0) * self.cell
        gx, gy = np.meshgrid(x, y, indexing="ij")
        along, across = c * gx + s * gy, -s * gx + c * gy
        inside = (np.abs(along) <= LENGTH / 2.0) & (np.abs(across) <= WIDTH / 2.0)
        grid[inside] = np.maximum(grid[inside], value)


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
                    "weights": GREY_WEIGHTS,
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


# --- the daemon link ------------------------------------------------------------------------------------


class DaemonLink:
    """The frame publisher and decision subscriber of one bridge run: a new stream per episode (`start_stream`)."""

    def __init__(self, iox2, prefix, wait_daemon, decision_timeout):
        self.iox2, self.decision_timeout = iox2, decision_timeout
        node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
        frames_name, decisions_name = f"{prefix}/frames", f"{prefix}/decisions"
        frame_service = pubsub(iox2, node, frames_name, SensorFrame, FRAME_BUFFER)
        self.publisher = frame_service.publisher_builder().create()
        self.notifier = event(iox2, node, frames_name).notifier_builder().create()
        self.subscriber = pubsub(iox2, node, decisions_name, Decision, DECISION_BUFFER).subscriber_builder().create()
        self.listener = event(iox2, node, decisions_name).listener_builder().create()
        self.node = node
        deadline = time.monotonic() + wait_daemon
        while frame_service.dynamic_config.number_of_subscribers == 0:
            if time.monotonic() > deadline:
                raise SystemExit(f"highway_bridge: no daemon subscribed to {frames_name}")
            time.sleep(0.01)
        self.start_stream(0)
        self.counts = {"frames": 0, "decisions": 0, "rejected": 0, "unanswered": 0}
        self.latencies = []

    def start_stream(self, first_frame_id):
        """Starts a new frame stream (a fresh stream id) whose first frame gets `first_frame_id`."""
        self.stream_id = int.from_bytes(os.urandom(8), "little")
        self.frame_id = first_frame_id

    def publish(self, fill):
        """Sends one frame (`fill(frame)` writes its sensors) and returns the daemon's action for it."""
        sample = self.publisher.loan_uninit()
        ctypes.memset(sample.payload_ptr, 0, ctypes.sizeof(SensorFrame))
        frame = sample.payload().contents
        h = frame.header
        h.capture_ns = time.monotonic_ns()
        h.magic, h.version = FRAME_MAGIC, FRAME_VERSION
        h.stream_id, h.frame_id = self.stream_id, self.frame_id
        fill(frame)
        h.publish_ns = time.monotonic_ns()
        sample.assume_init().send()
        self.notifier.notify()
        self.counts["frames"] += 1
        action = self.await_decision()
        self.frame_id += 1
        return action

    def await_decision(self):
        """The action decided for the current frame; IDLE if the daemon refused it or did not answer."""
        wait_until = time.monotonic() + self.decision_timeout
        while time.monotonic() < wait_until:
            self.listener.timed_wait(self.iox2.Duration.from_millis(100))
            while True:
                received = self.subscriber.receive()
                if received is None:
                    break
                d = received.payload().contents
                fields = (d.magic, d.version, d.stream_id, d.frame_id, d.status, d.action, d.capture_ns)
                received.delete()
                magic, version, sid, fid, status, chosen, capture_ns = fields
                if (magic, version, sid, fid) != (DECISION_MAGIC, DECISION_VERSION, self.stream_id, self.frame_id):
                    continue
                if status == STATUS_OK and chosen < ACTIONS:
                    self.counts["decisions"] += 1
                    self.latencies.append((time.monotonic_ns() - capture_ns) / 1000.0)
                    return int(chosen)
                self.counts["rejected"] += 1
                return IDLE
        self.counts["unanswered"] += 1
        return IDLE


# --- episodes --------------------------------------------------------------------------------------------


class Sensors:
    """The model's sensor geometry: its frame geometry, and the pseudo-image drawn from the env's scan."""

    def __init__(self, manifest, reference_white=False):
        sensors = manifest["sensors"]
        self.reference_white = reference_white
        self.bev, self.lidar, pseudo = sensors["bev"], sensors["lidar"], sensors["pseudo"]
        self.geometry = SensorGeometry(
            self.bev["size"][0], self.bev["size"][1], pseudo["size"][0], pseudo["size"][1], self.lidar["cells"],
            self.bev["scaling"], pseudo["cell"], self.lidar["range"],
        )
        self.pseudo = PseudoImage(pseudo["size"][0], pseudo["size"][1], pseudo["cell"], self.lidar["cells"],
                                  self.lidar["range"])

    def filler(self, env, obs):
        """A function writing observation `obs` of `env` into a frame."""
        grey, scan = obs
        ego = env.unwrapped.vehicle
        scan = np.asarray(scan, dtype=np.float32)

        def fill(frame):
            frame.header.geometry = self.geometry
            frame.header.sim_substep = env.unwrapped.steps
            k = frame.kinematics
            k.x, k.y = float(ego.position[0]), float(ego.position[1])
            k.vx, k.vy = float(ego.velocity[0]), float(ego.velocity[1])
            k.heading, k.speed = float(ego.heading), float(ego.speed)
            n_bev = self.bev["size"][0] * self.bev["size"][1]
            bev = np.ctypeslib.as_array(frame.bev)[:n_bev]
            bev[:] = np.asarray(grey[-1], dtype=np.uint8).reshape(-1)
            if self.reference_white:
                bev[bev == 255] = REFERENCE_WHITE
            np.ctypeslib.as_array(frame.lidar)[: self.lidar["cells"]] = scan
            grid = self.pseudo.render(scan, ego.heading, ego.speed)
            np.ctypeslib.as_array(frame.pseudo)[: grid.size] = grid.reshape(-1)

        return fill


def drive_episode(env, link, sensors, seed, max_frames):
    """One episode on `seed`, every action decided by the daemon; its return, length and actions."""
    obs, _ = env.reset(seed=seed)
    link.start_stream(episode_frame_seed(seed, 0))
    episode = {"seed": seed, "return": 0.0, "length": 0, "done": False, "crashed": False, "actions": []}
    speed = 0.0
    while not episode["done"] and (max_frames is None or episode["length"] < max_frames):
        action = link.publish(sensors.filler(env, obs))
        obs, reward, terminated, truncated, info = env.step(action)
        episode["return"] += float(reward)
        episode["length"] += 1
        episode["actions"].append(action)
        speed += float(info["speed"])
        episode["done"] = bool(terminated or truncated)
        episode["crashed"] = bool(info["crashed"])
    episode["mean_speed"] = speed / max(episode["length"], 1)
    return episode


# --- agreement with the native simulator ------------------------------------------------------------------

# Returns of identical episodes agree to this (the simulators' states agree to ~1e-15, rewards follow).
RETURN_TOLERANCE = 1e-6


def native_episodes(spikedrive, model, first_seed, episodes):
    """`spikedrive eval --json` of the same model and seeds: its per-episode returns and actions."""
    command = [spikedrive, "eval", "--model", model, "--seed", str(first_seed), "--episodes", str(episodes),
               "--json"]
    try:
        done = subprocess.run(command, capture_output=True, text=True, check=False)
    except OSError as e:
        raise SystemExit(f"highway_bridge: cannot run {spikedrive}: {e}") from e
    if done.returncode != 0:
        raise SystemExit(f"highway_bridge: {' '.join(command)} failed:\n{done.stderr}")
    report = json.loads(done.stdout)
    return [{"return": r, "actions": a} for r, a in zip(report["returns"], report["actions"], strict=True)]


def agreement(bridged, native):
    """Per seed: identical (every action and the return within RETURN_TOLERANCE) or the first step whose
    action differs (None when only the return or the length does)."""
    rows = []
    for b, n in zip(bridged, native, strict=True):
        first = next((k for k, (x, y) in enumerate(zip(b["actions"], n["actions"])) if x != y), None)
        if first is None and len(b["actions"]) != len(n["actions"]):
            first = min(len(b["actions"]), len(n["actions"]))
        same = first is None and abs(b["return"] - n["return"]) <= RETURN_TOLERANCE
        rows.append({"seed": b["seed"], "identical": same, "first_divergence": first,
                     "return_bridge": b["return"], "return_native": n["return"]})
    return rows


def print_agreement(rows, out):
    """The per-seed table and both means, for people."""
    print(f"{'seed':>6} {'identical':>9} {'diverges at':>11} {'HighwayEnv':>11} {'native':>9}", file=out)
    for r in rows:
        step = "-" if r["first_divergence"] is None else str(r["first_divergence"])
        print(f"{r['seed']:>6} {str(r['identical']).lower():>9} {step:>11} {r['return_bridge']:>11.4f} "
              f"{r['return_native']:>9.4f}", file=out)
    n = len(rows)
    same = sum(r["identical"] for r in rows)
    print(f"identical {same}/{n}; mean return HighwayEnv {mean([r['return_bridge'] for r in rows]):.4f}, "
          f"native {mean([r['return_native'] for r in rows]):.4f}", file=out)


def mean(values):
    return sum(values) / len(values) if values else 0.0


def percentile(values, q):
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


# --- recorded scans ---------------------------------------------------------------------------------------


def parse_geometry(text):
    """`ROWSxCOLS:CELL`, e.g. 150x150:0.5."""
    try:
        size, cell = text.split(":")
        rows, cols = (int(v) for v in size.split("x"))
        cell = float(cell)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"geometry {text!r} is not ROWSxCOLS:CELL") from e
    if rows < 1 or cols < 1 or not (math.isfinite(cell) and cell > 0):
        raise argparse.ArgumentTypeError(f"geometry {text!r}: sides must be >= 1 and the cell > 0")
    return rows, cols, cell


def record_scans(env, sensors, args):
    """Writes one JSON line per observation (after reset and after each step) of an episode driven by
    numpy.random.default_rng(seed) actions: the LiDAR scan of the real env, the ego state and this
    bridge's pseudo-image of every --geometry."""
    lidar = sensors.lidar
    images = [PseudoImage(r, c, cell, lidar["cells"], lidar["range"]) for r, c, cell in args.geometry]
    rng = np.random.default_rng(args.seed)
    obs, _ = env.reset(seed=args.seed)
    tmp = f"{args.record_scans}.tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        for step in range(args.frames + 1):
            ego = env.unwrapped.vehicle
            scan = np.asarray(obs[1], dtype=np.float32)
            row = {"step": step, "position": [float(p) for p in ego.position], "heading": float(ego.heading),
                   "speed": float(ego.speed), "scan": scan.reshape(-1).tolist(),
                   "images": [{"size": [p.rows, p.cols], "cell": p.cell,
                               "image": p.render(scan, ego.heading, ego.speed).reshape(-1).tolist()}
                              for p in images]}
            f.write(json.dumps(row) + "\n")
            if step < args.frames:
                obs, *_ = env.step(int(rng.integers(ACTIONS)))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, args.record_scans)
    folder = os.open(os.path.dirname(os.path.abspath(args.record_scans)), os.O_RDONLY)
    try:
        os.fsync(folder)
    finally:
        os.close(folder)
    return {"recorded": args.frames + 1, "file": args.record_scans}


# --- main ------------------------------------------------------------------------------------------------


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("--model", required=True, help="model folder whose manifest gives the sensor geometry")
    parser.add_argument("--service-prefix", default="spikedrive")
    parser.add_argument("--seed", type=int, default=0, help="(first) episode seed")
    parser.add_argument("--episodes", type=int, default=1, help="episodes on seeds --seed, --seed + 1, ...")
    parser.add_argument("--frames", type=int, default=None, help="stop each episode after N frames")
    parser.add_argument("--duration", type=float, default=None, help="episode length [s] (highway-v0: 40)")
    parser.add_argument("--native", metavar="SPIKEDRIVE",
                        help="compare every episode with `SPIKEDRIVE eval` of the same model and seeds")
    parser.add_argument("--reference-white", action="store_true",
                        help="publish the lane markings' grey 255 as the reference build's 254 (see above)")
    parser.add_argument("--record-scans", metavar="FILE",
                        help="no daemon: record LiDAR scans and pseudo-images of one episode (see above)")
    parser.add_argument("--geometry", type=parse_geometry, action="append",
                        help="pseudo-image ROWSxCOLS:CELL for --record-scans (repeatable; default: the model's)")
    parser.add_argument("--decision-timeout", type=float, default=5.0, help="seconds to wait per decision")
    parser.add_argument("--wait-daemon", type=float, default=30.0, help="seconds to wait for a daemon")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.frames is not None and args.frames < 0:
        parser.error("--frames must be >= 0")
    if args.native and (args.duration is not None or args.frames is not None):
        parser.error("--native compares whole highway-v0 episodes: no --duration or --frames")
    if args.record_scans and args.frames is None:
        parser.error("--record-scans needs --frames (the steps to record)")
    return args


def main():
    args = parse_args()
    check_layout()
    if os.environ.get("SDL_VIDEODRIVER") == "dummy":
        # With the dummy driver HighwayEnv renders all-black grayscale observations (its EnvViewer is
        # disabled; docs/highway-v0.md section 10.1).
        os.environ["SDL_VIDEODRIVER"] = "offscreen"
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers highway-v0)

    with open(os.path.join(args.model, "manifest.json"), encoding="utf-8") as f:
        manifest = json.load(f)
    sensors = Sensors(manifest, args.reference_white)
    env = make_env(gym, manifest["sensors"], manifest["policy_frequency"], args.duration)
    if args.record_scans:
        pseudo = manifest["sensors"]["pseudo"]
        args.geometry = args.geometry or [(pseudo["size"][0], pseudo["size"][1], pseudo["cell"])]
        print(json.dumps(record_scans(env, sensors, args)))
        return 0

    import iceoryx2 as iox2

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    link = DaemonLink(iox2, args.service_prefix, args.wait_daemon, args.decision_timeout)
    episodes = []
    for seed in range(args.seed, args.seed + args.episodes):
        episodes.append(drive_episode(env, link, sensors, seed, args.frames))
        if args.episodes > 1:
            print(f"highway_bridge: episode {len(episodes)}/{args.episodes} (seed {seed}) return "
                  f"{episodes[-1]['return']:.4f}", file=sys.stderr, flush=True)
    summary = dict(link.counts)
    summary["white_grey"] = white_grey(manifest["sensors"]["bev"]["size"])
    summary["reference_white"] = args.reference_white
    summary["steps"] = sum(e["length"] for e in episodes)
    summary["mean_return"] = mean([e["return"] for e in episodes])
    summary["latency_us"] = {"p50": percentile(link.latencies, 0.5), "p99": percentile(link.latencies, 0.99),
                             "max": max(link.latencies, default=0.0)}
    summary["episodes"] = episodes
    if args.native:
        rows = agreement(episodes, native_episodes(args.native, args.model, args.seed, args.episodes))
        summary["agreement"] = rows
        summary["identical"] = sum(r["identical"] for r in rows)
        summary["mean_return_native"] = mean([r["return_native"] for r in rows])
        print_agreement(rows, sys.stderr)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
