"""controller_node as a real process on sim time: 30 Hz, clamped, drops stale estimates."""

from __future__ import annotations

import time

import numpy as np

from cbc_sim.bag import BagWriter, open_bag, read_messages
from cbc_sim.dataset import DatasetSpec, write_dataset
from cbc_sim.params import SimParams
from cbc_sim.ros_convert import header, odometry_msg
from cbc_policy.cloning import cloning_samples, load_episodes, selection_graph, train_policy
from cbc_policy.policy import PolicyConfig

NEIGHBOURS_UNTIL_S = 3.0


def make_policy(tmp_path):
    p = SimParams()
    p.scenario.name = "two_groups"
    write_dataset(tmp_path / "d", p, DatasetSpec(sims=20, steps=120, stride=1, seed=1), progress=False)
    ep = load_episodes(tmp_path / "d")
    samples = cloning_samples(ep, selection_graph(ep, "truth"), 4)
    train_policy(samples, PolicyConfig(epochs=4), tmp_path / "policy.npz", {"selection": "truth"}, progress=False)
    return tmp_path / "policy.npz"


def write_input_bag(path):
    from cbc_msgs.msg import Neighbor, NeighborArray
    with BagWriter(path) as bag:
        for k in range(int(6.0 * 30)):
            t_ns = int(round(k / 30 * 1e9))
            bag.write_msg("/robot_1/odom", t_ns, odometry_msg(t_ns, "robot_1/base_link", np.zeros(2), 0.0, np.zeros(3)))
            if k / 30 < NEIGHBOURS_UNTIL_S:
                msg = NeighborArray(header=header(t_ns, "robot_1/base_link"))
                n = Neighbor(header=msg.header, track_id=0)
                n.position.x, n.position.y = 2.5, 0.3          # far: the policy wants full speed
                if k == 30:
                    n.position.x = float("nan")                  # must be rejected
                msg.neighbors.append(n)
                bag.write_msg("/robot_1/neighbors", t_ns, msg)


def run_controller(ros_processes, tmp_path, params: dict, rate: float = 1.0) -> tuple:
    """Play tmp_path/input into a real controller_node (robot_1, sim time) with `params` at `rate`
    times real time; (the stopped controller process, [(bag time s, [vx, vy, omega])] of its
    recorded cmd_vel)."""
    rec = ros_processes("cbc_sim", "recorder_node", {"out": str(tmp_path / "out"), "topics": ["/robot_1/cmd_vel"],
                                                    "use_sim_time": True})
    ctl = ros_processes("cbc_policy", "controller_node", {"use_sim_time": True, **params},
                        ros_args=["-r", "__ns:=/robot_1"])
    rec.wait_for_output("publisher(s) on /robot_1/cmd_vel", timeout_s=60)   # else early commands go unrecorded
    player = ros_processes("cbc_sim", "player_node", {"bag": str(tmp_path / "input"), "startup_wait_s": 3.0,
                                                      "wait_for_subscribers": True, "rate": rate})
    assert player.wait(timeout=60) == 0, player.output()
    time.sleep(0.5)
    for p in (ctl, rec):
        p.interrupt()
        assert p.wait(timeout=10) == 0, p.output()
    return ctl, [(t * 1e-9, np.array([m.linear.x, m.linear.y, m.angular.z]))
                 for _, t, m in read_messages(open_bag(tmp_path / "out"), ["/robot_1/cmd_vel"])]


def test_controller_rate_clamp_and_stale_estimates(ros_processes, tmp_path):
    policy = make_policy(tmp_path)
    write_input_bag(tmp_path / "input")
    ctl, cmds = run_controller(ros_processes, tmp_path, {"policy_file": str(policy), "estimate_timeout_s": 0.5})
    assert "rejected a neighbors message with NaN" in ctl.output()
    times = np.array([t for t, _ in cmds])
    # the rate from what the controller published over the bag's clock (0 .. 179/30 s), not from
    # when the recorder took each command in: under load its receive stamps bunch (once, at a
    # load average of 13, 143 of 174 commands fell in a 4-s window, "35.8 Hz")
    clock_span_s = (int(6.0 * 30) - 1) / 30
    assert abs(len(cmds) / clock_span_s - 30.0) <= 1.5, f"{len(cmds) / clock_span_s:.1f} Hz of sim time"
    speeds = np.array([np.linalg.norm(c[:2]) for _, c in cmds])
    assert speeds.max() <= 0.2 + 1e-6
    early = speeds[(times > 0.5) & (times < NEIGHBOURS_UNTIL_S)]
    assert early.mean() > 0.15                      # attracted by a far neighbour, clamped at 0.2
    late = np.array([c for t, c in cmds if t > NEIGHBOURS_UNTIL_S + 0.5 + 0.1])
    assert len(late) > 20 and np.allclose(late, 0.0)     # estimates went stale: stand still


LATE_ODOMETRY_STEPS = 60
ODOMETRY_LATE_NS = 15_000_000


def late_odometry_inputs(k: int) -> tuple:
    """Step k's neighbour (relative position, relative velocity) and the robot's own velocity
    (odometry), each changing every step so that a command shows which step's it used."""
    return (np.array([0.6 + 0.004 * k, 0.2]), np.array([0.02, -0.01]), np.array([0.04 + 0.002 * k, 0.01]))


def test_in_lockstep_a_tick_waits_for_the_odometry_of_its_step(ros_processes, tmp_path):
    from cbc_msgs.msg import Neighbor, NeighborArray
    from conftest import REPO
    from cbc_policy.policy import SelectionRule, act_on_estimates, load_policy
    policy_file = REPO / "models" / "policy_cpu.npz"
    with BagWriter(tmp_path / "input") as bag:
        for k in range(LATE_ODOMETRY_STEPS):
            t_ns = int(round(k / 30 * 1e9))
            rel_pos, rel_vel, own = late_odometry_inputs(k)
            msg = NeighborArray(header=header(t_ns, "robot_1/base_link"))
            n = Neighbor(header=msg.header, track_id=0)
            n.position.x, n.position.y = rel_pos
            n.velocity.x, n.velocity.y = rel_vel
            msg.neighbors.append(n)
            bag.write_msg("/robot_1/neighbors", t_ns, msg)
            # the odometry of the step (stamped like it) comes 15 ms of bag time after its neighbours
            bag.write_msg("/robot_1/odom", t_ns + ODOMETRY_LATE_NS,
                          odometry_msg(t_ns, "robot_1/base_link", np.zeros(2), 0.0, np.r_[own, 0.0]))
    # The player, unlike sim_node in lockstep, does not wait for the controller's command: at 1x
    # a controller held up for more than a tick (33 ms) saw the clock move on and acted on what it
    # had, as it must, and a step's command was missing (3 of 28 runs on an idle 2-core machine
    # at e16a26a, up to 4 of 10 later, 2026-12-24).  At a quarter of real time a tick has 133 ms.
    _, recorded = run_controller(ros_processes, tmp_path, {"policy_file": str(policy_file), "lockstep": True},
                                 rate=0.25)
    policy, selection = load_policy(policy_file), SelectionRule(n_max=load_policy(policy_file).n_max)

    def command(k: int, odometry_step: int) -> np.ndarray:
        rel_pos, rel_vel, _ = late_odometry_inputs(k)
        own = late_odometry_inputs(odometry_step)[2]
        return act_on_estimates(policy, selection, rel_pos, rel_vel, np.zeros(1), own, 0.2, 1.5)

    cmds = [c for _, c in recorded]
    assert len(cmds) >= LATE_ODOMETRY_STEPS - 5, len(cmds)
    # the commands of ticks 1.. in order (the first tick may come before any neighbour)
    own_odometry = [command(k, k) for k in range(1, LATE_ODOMETRY_STEPS)]
    previous_odometry = [command(k, k - 1) for k in range(1, LATE_ODOMETRY_STEPS)]
    start = next(i for i, c in enumerate(cmds) if np.array_equal(c, own_odometry[0]) or
                 np.array_equal(c, previous_odometry[0]))
    got = cmds[start:start + len(own_odometry) - 1]
    assert len(got) >= LATE_ODOMETRY_STEPS - 6, (start, len(cmds))
    assert not any(np.array_equal(a, b) for a, b in zip(own_odometry, previous_odometry))
    assert all(np.array_equal(c, want) for c, want in zip(got, own_odometry)), \
        [(i, c, want) for i, (c, want) in enumerate(zip(got, own_odometry)) if not np.array_equal(c, want)][:3]
