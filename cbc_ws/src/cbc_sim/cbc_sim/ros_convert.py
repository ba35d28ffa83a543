"""Conversions between numpy arrays and ROS messages, shared by nodes and offline tools.

Builders return rclpy message objects (also serialisable offline with
rclpy.serialization, without a running node).  Readers are duck-typed: they work
on rclpy messages and on the dataclasses rosbags' AnyReader returns.
This module imports message packages only, never the rclpy node API.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError

IMAGE_ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "32FC1": 1}


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int):
    from builtin_interfaces.msg import Time
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def header(stamp_ns: int, frame_id: str):
    from std_msgs.msg import Header
    return Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)


def image_msg(array: np.ndarray, stamp_ns: int, frame_id: str, encoding: str = "rgb8"):
    """sensor_msgs/Image from an [H, W, 3] uint8 (or [H, W] float32 for 32FC1) array.

    The data goes in as `bytes`: filling the field from a numpy array costs seconds
    for a large frame in rclpy, from bytes milliseconds.
    """
    from sensor_msgs.msg import Image
    arr = np.ascontiguousarray(array)
    msg = Image()
    msg.header = header(stamp_ns, frame_id)
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(arr.strides[0])
    msg.data = arr.tobytes()
    return msg


def image_array(msg, expect_shape: tuple | None = None, expect_encoding: str | None = None) -> np.ndarray:
    """numpy view of a sensor_msgs/Image; InputError names what is wrong."""
    enc = msg.encoding
    if enc not in IMAGE_ENCODINGS:
        raise InputError("image", "encoding", f"unsupported encoding {enc!r} (expected one of "
                         f"{', '.join(IMAGE_ENCODINGS)})")
    if expect_encoding and enc != expect_encoding:
        raise InputError("image", "encoding", f"expected {expect_encoding}, got {enc}")
    channels = IMAGE_ENCODINGS[enc]
    dtype = np.float32 if enc == "32FC1" else np.uint8
    row_bytes = msg.width * channels * np.dtype(dtype).itemsize
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data, np.uint8)
    if msg.step < row_bytes or len(data) < msg.step * msg.height:
        raise InputError("image", "data", f"{len(data)} bytes do not hold {msg.height} rows of step "
                         f"{msg.step} for {msg.width}x{msg.height} {enc}")
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row_bytes]
    arr = np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width, channels)
    if channels == 1:
        arr = arr[..., 0]
    if enc == "bgr8":
        arr = arr[..., ::-1]
    if expect_shape is not None and tuple(arr.shape[:2]) != tuple(expect_shape):
        raise InputError("image", "size", f"expected {expect_shape[1]}x{expect_shape[0]} pixels, "
                         f"got {msg.width}x{msg.height}")
    return arr


def yaw_to_quaternion(yaw: float):
    from geometry_msgs.msg import Quaternion
    return Quaternion(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2)))


def quaternion_to_yaw(q) -> float:
    return float(np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))


def odometry_msg(stamp_ns: int, robot_frame: str, xy: np.ndarray, yaw: float, cmd_body: np.ndarray,
                 world_frame: str = "world"):
    """nav_msgs/Odometry: pose in the world frame, twist in the body frame (REP 105)."""
    from nav_msgs.msg import Odometry
    msg = Odometry()
    msg.header = header(stamp_ns, world_frame)
    msg.child_frame_id = robot_frame
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(xy[0]), float(xy[1])
    msg.pose.pose.orientation = yaw_to_quaternion(yaw)
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = float(cmd_body[0]), float(cmd_body[1])
    msg.twist.twist.angular.z = float(cmd_body[2])
    return msg


def twist_msg(cmd_body: np.ndarray):
    from geometry_msgs.msg import Twist
    msg = Twist()
    msg.linear.x, msg.linear.y, msg.angular.z = (float(c) for c in cmd_body[:3])
    return msg


def twist_array(msg) -> np.ndarray:
    return np.array([msg.linear.x, msg.linear.y, msg.angular.z], float)


def graph_msg(stamp_ns: int, agent_ids, probability: np.ndarray, edges: np.ndarray | None = None,
              frame_id: str = "world"):
    """cbc_msgs/InteractionGraph, row-major N x N."""
    from cbc_msgs.msg import InteractionGraph
    p = np.asarray(probability, np.float32)
    n = p.shape[0]
    msg = InteractionGraph()
    msg.header = header(stamp_ns, frame_id)
    msg.num_agents = n
    msg.agent_ids = [int(a) for a in agent_ids]
    msg.edge_probability = p.reshape(-1).tolist()
    msg.edges = [] if edges is None else np.asarray(edges, np.uint8).reshape(-1).tobytes()
    return msg


def graph_arrays(msg) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(agent_ids [N], probability [N, N], edges [N, N] or None) of an InteractionGraph."""
    n = int(msg.num_agents)
    prob = np.asarray(msg.edge_probability, np.float32)
    if prob.size != n * n:
        raise InputError("InteractionGraph", "edge_probability", f"expected {n * n} values for "
                         f"num_agents={n}, got {prob.size}")
    edges = np.frombuffer(bytes(msg.edges), np.uint8) if len(msg.edges) else None
    if edges is not None and edges.size != n * n:
        raise InputError("InteractionGraph", "edges", f"expected {n * n} values or none, got {edges.size}")
    ids = np.asarray(msg.agent_ids, int)
    return ids, prob.reshape(n, n), None if edges is None else edges.reshape(n, n)


def swarm_state_msg(stamp_ns: int, ids, pos: np.ndarray, yaw: np.ndarray, vel: np.ndarray,
                    omega: np.ndarray, group: np.ndarray, adj: np.ndarray | None):
    from cbc_msgs.msg import RobotState, SwarmState
    msg = SwarmState()
    msg.header = header(stamp_ns, "world")
    for k, rid in enumerate(ids):
        msg.robots.append(RobotState(robot_id=int(rid), x_m=float(pos[k, 0]), y_m=float(pos[k, 1]),
                                     yaw_rad=float(yaw[k]), vx_mps=float(vel[k, 0]), vy_mps=float(vel[k, 1]),
                                     omega_radps=float(omega[k]), group=int(group[k])))
    if adj is not None:
        msg.graph = graph_msg(stamp_ns, ids, adj.astype(np.float32), adj)
    return msg


def swarm_state_arrays(msg) -> dict:
    """Arrays of a SwarmState: ids, pos [N, 2], yaw, vel [N, 2], omega, group, adj or None."""
    robots = msg.robots
    out = {
        "ids": np.array([r.robot_id for r in robots], int),
        "pos": np.array([[r.x_m, r.y_m] for r in robots], float).reshape(-1, 2),
        "yaw": np.array([r.yaw_rad for r in robots], float),
        "vel": np.array([[r.vx_mps, r.vy_mps] for r in robots], float).reshape(-1, 2),
        "omega": np.array([r.omega_radps for r in robots], float),
        "group": np.array([r.group for r in robots], int),
        "adj": None,
    }
    if msg.graph.num_agents:
        _, prob, edges = graph_arrays(msg.graph)
        out["adj"] = edges if edges is not None else (prob > 0.5).astype(np.uint8)
    return out


def detection_array_msg(stamp_ns: int, frame_id: str, boxes_px: np.ndarray, scores: np.ndarray,
                        bearings: np.ndarray, field_angles_rad: np.ndarray, attention: np.ndarray | None = None,
                        panorama_size: tuple = (0, 0), panorama_stamp_ns: int | None = None,
                        capture_stamps_ns: np.ndarray | None = None):
    """cbc_msgs/DetectionArray: boxes [K, 4] (u0, v0, u1, v1 px), scores [K], unit bearings [K, 3],
    field angles [K] rad, attention [K] (-1 = not scored); panorama_size = (height, width) px;
    capture_stamps_ns [K]: each detection's own stamp (None: the array's)."""
    from cbc_msgs.msg import Detection, DetectionArray
    msg = DetectionArray()
    msg.header = header(stamp_ns, frame_id)
    msg.panorama_stamp = ns_to_stamp(stamp_ns if panorama_stamp_ns is None else panorama_stamp_ns)
    msg.panorama_height_px, msg.panorama_width_px = int(panorama_size[0]), int(panorama_size[1])
    for k in range(len(scores)):
        d = Detection()
        d.header = msg.header if capture_stamps_ns is None else header(int(capture_stamps_ns[k]), frame_id)
        d.u_min_px, d.v_min_px, d.u_max_px, d.v_max_px = (float(c) for c in boxes_px[k])
        d.score = float(scores[k])
        d.bearing.x, d.bearing.y, d.bearing.z = (float(c) for c in bearings[k])
        d.field_angle_rad = float(field_angles_rad[k])
        d.attention = -1.0 if attention is None else float(attention[k])
        msg.detections.append(d)
    return msg


def camera_stamps_msg(stamp_ns: int, frame_id: str, camera_stamps_ns) -> object:
    """cbc_msgs/CameraStamps of a panorama stamped stamp_ns, made of frames captured at camera_stamps_ns."""
    from cbc_msgs.msg import CameraStamps
    return CameraStamps(header=header(stamp_ns, frame_id), camera_stamps=[ns_to_stamp(int(t)) for t in camera_stamps_ns])


def capture_age_s(frame_stamp, detection_stamp) -> float:
    """How long (s) before its DetectionArray's stamp a detection's camera frame was captured
    (cbc_msgs/Detection: a zero stamp means the array's)."""
    t_ns = stamp_to_ns(detection_stamp)
    return 0.0 if t_ns == 0 else (stamp_to_ns(frame_stamp) - t_ns) * 1e-9


def detection_array_arrays(msg) -> dict:
    """Arrays of a DetectionArray: boxes [K, 4], scores, bearings [K, 3], field_angles, attention,
    capture_ages_s (capture_age_s of each detection)."""
    dets = msg.detections
    return {
        "capture_ages_s": np.array([capture_age_s(msg.header.stamp, d.header.stamp) for d in dets], float),
        "boxes": np.array([[d.u_min_px, d.v_min_px, d.u_max_px, d.v_max_px] for d in dets], float).reshape(-1, 4),
        "scores": np.array([d.score for d in dets], float),
        "bearings": np.array([[d.bearing.x, d.bearing.y, d.bearing.z] for d in dets], float).reshape(-1, 3),
        "field_angles": np.array([d.field_angle_rad for d in dets], float),
        "attention": np.array([d.attention for d in dets], float),
    }
