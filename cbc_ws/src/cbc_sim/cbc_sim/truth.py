"""A bag's ground truth (/swarm/ground_truth: the simulator's, or motion capture's) as arrays,
and the robots' poses at any time between its messages.

Every consumer of recorded truth reads it here: the estimator's labelling and replay
(cbc_estimation.labelled_errors) and the attention labels (cbc_perception.labels), which
need the poses at each camera frame's own capture time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .kinematics import interpolate_pose

GROUND_TRUTH = "/swarm/ground_truth"


@dataclass
class TruthSeries:
    """Ground truth as arrays: stamp_ns [T] (increasing), ids [N], pos [T, N, 2] m, yaw [T, N] rad,
    vel [T, N, 2] m/s (world frame), group [N]; adj [T, N, N] bool, the true interaction graph of
    each message (None when a message has none)."""
    stamp_ns: np.ndarray
    ids: np.ndarray
    pos: np.ndarray
    yaw: np.ndarray
    vel: np.ndarray
    group: np.ndarray
    adj: np.ndarray | None = None

    def at(self, t_ns: int, max_gap_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(pos [N, 2], yaw [N], vel [N, 2]) at t_ns, linear between the two messages around it
        (yaw along the shorter turn); None when t_ns lies outside the series or the messages
        around it are more than max_gap_s apart."""
        k = int(np.searchsorted(self.stamp_ns, t_ns))
        if k < len(self.stamp_ns) and self.stamp_ns[k] == t_ns:
            return self.pos[k], self.yaw[k], self.vel[k]
        if k == 0 or k == len(self.stamp_ns):
            return None
        t0, t1 = self.stamp_ns[k - 1], self.stamp_ns[k]
        if (t1 - t0) * 1e-9 > max_gap_s:
            return None
        w = (t_ns - t0) / (t1 - t0)
        pos, yaw = interpolate_pose(self.pos[k - 1], self.yaw[k - 1], self.pos[k], self.yaw[k], w)
        vel = (1 - w) * self.vel[k - 1] + w * self.vel[k]
        return pos, yaw, vel

    def graph_at(self, t_ns: int) -> np.ndarray | None:
        """The true graph [N, N] of the latest message at or before t_ns (None: none)."""
        k = int(np.searchsorted(self.stamp_ns, t_ns, side="right")) - 1
        return None if self.adj is None or k < 0 else self.adj[k]


def read_truth(reader, path: Path) -> TruthSeries:
    """The bag's /swarm/ground_truth as a TruthSeries; InputError when it is missing, empty or
    changes its robots."""
    from .bag import read_messages, require_topics
    from .ros_convert import stamp_to_ns, swarm_state_arrays
    require_topics(reader, path, {GROUND_TRUTH: "cbc_msgs/SwarmState: every robot's true pose"})
    rows = {}
    for _, _, msg in read_messages(reader, [GROUND_TRUTH]):
        rows[stamp_to_ns(msg.header.stamp)] = swarm_state_arrays(msg)
    if not rows:
        raise InputError(path, GROUND_TRUTH, "no messages")
    stamps = sorted(rows)
    ids = rows[stamps[0]]["ids"]
    for t in stamps:
        if not np.array_equal(rows[t]["ids"], ids):
            raise InputError(path, GROUND_TRUTH, f"robot ids change at stamp {t} ns ({rows[t]['ids'].tolist()} "
                             f"after {ids.tolist()}): expected the same robots in every message")
        if not all(np.isfinite(rows[t][k]).all() for k in ("pos", "yaw", "vel")):
            raise InputError(path, GROUND_TRUTH, f"NaN or inf pose or velocity at stamp {t} ns")
    adj = None
    if all(rows[t]["adj"] is not None and rows[t]["adj"].shape == (len(ids), len(ids)) for t in stamps):
        adj = np.array([rows[t]["adj"] for t in stamps], bool)
    return TruthSeries(np.array(stamps, np.int64), ids, *(np.array([rows[t][k] for t in stamps]) for k in
                                                          ("pos", "yaw", "vel")), rows[stamps[0]]["group"], adj)
