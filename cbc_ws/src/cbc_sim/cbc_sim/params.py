"""Parameters of the kinematic swarm world and its expert, with documented defaults.

All lengths in metres, times in seconds, angles in radians.  `validate()` stops
impossible configurations before any work, naming the parameter and the range.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from .errors import ConfigError, require_choice, require_range

GRAPH_RULES = ("range", "knn", "vision")
SCENARIOS = ("flocking", "two_groups")
LEADER_PATTERNS = ("circle", "line", "uturn")

# Roles of agents (int codes stored in datasets as `role`).
FOLLOWER, LEADER, WALKER = 0, 1, 2


@dataclass
class RobotParams:
    diameter_m: float = 0.3          # physical diameter of every robot (also the PLKF's l)
    height_m: float = 0.25           # body height, for rendering
    max_speed_mps: float = 0.2       # |v| is clipped to this (the paper's robots)
    max_omega_radps: float = 1.5     # |yaw rate| clip
    # Heading disturbance (wheel slip, uneven floor): white noise on the yaw rate, rad/sqrt(s).
    # Holonomic robots keep their world velocity, so positions are unaffected; but the
    # expert's demonstrations then show how it corrects its heading, which a cloned
    # policy needs once its own small errors turn it away from the training states.
    yaw_disturbance_std: float = 0.3

    def validate(self) -> None:
        require_range("robot.diameter_m", self.diameter_m, 0.0, lo_open=True)
        require_range("robot.height_m", self.height_m, 0.0, lo_open=True)
        require_range("robot.max_speed_mps", self.max_speed_mps, 0.0, lo_open=True)
        require_range("robot.max_omega_radps", self.max_omega_radps, 0.0, lo_open=True)
        require_range("robot.yaw_disturbance_std", self.yaw_disturbance_std, 0.0)


@dataclass
class ExpertParams:
    """The paper's flocking law for followers.

    v_i = flock_gain * sum_{j in I_i} (1 - k^3 / |r_ij|^3) r_ij
          + migration_gain * unit(destination - p_i)      (only when a destination is set)
    then clipped to the robot's max speed.  r_ij = p_j - p_i.  The robots are holonomic
    and see all around, so by default the expert does not turn (yaw_gain = 0); with
    yaw_gain > 0 it turns toward its motion: omega = yaw_gain * sin(atan2(v) - yaw).
    (A turning expert is hard to clone from neighbour states: the heading it corrects is
    its own, which the neighbours' body-frame states show only indirectly; measured:
    closed-loop action error 0.6-1.3 with turning, 0.05 without.)
    """

    spacing_m: float = 0.8           # k: desired inter-robot distance (robot experiment: 0.8 m)
    flock_gain: float = 0.5          # 1/s; 0.5 makes a follower trail a 0.12 m/s leader by ~0.9 m
    migration_gain_mps: float = 0.1  # speed of the migration term toward a destination
    yaw_gain: float = 0.0            # 1/s (0: the expert keeps its heading)
    min_turn_speed_mps: float = 0.02  # below this speed the heading is held (no turning on the spot)
    min_distance_m: float = 0.05     # |r| is floored here so the repulsion stays finite
    leader_speed_mps: float = 0.12   # speed of a leader along its predefined path
    leader_path_gain: float = 1.0    # 1/s, pulls a leader back onto its path (integration drift)
    circle_radius_m: float = 1.2
    uturn_radius_m: float = 0.6
    walker_speed_mps: float = 0.1
    walker_turn_std_radps: float = 0.8   # heading random walk of random walkers, rad/sqrt(s)

    def validate(self) -> None:
        require_range("expert.spacing_m", self.spacing_m, 0.0, lo_open=True)
        require_range("expert.flock_gain", self.flock_gain, 0.0)
        require_range("expert.migration_gain_mps", self.migration_gain_mps, 0.0)
        require_range("expert.yaw_gain", self.yaw_gain, 0.0)
        require_range("expert.min_turn_speed_mps", self.min_turn_speed_mps, 0.0)
        require_range("expert.min_distance_m", self.min_distance_m, 0.0, lo_open=True)
        require_range("expert.leader_speed_mps", self.leader_speed_mps, 0.0)
        require_range("expert.leader_path_gain", self.leader_path_gain, 0.0)
        require_range("expert.circle_radius_m", self.circle_radius_m, 0.0, lo_open=True)
        require_range("expert.uturn_radius_m", self.uturn_radius_m, 0.0, lo_open=True)
        require_range("expert.walker_speed_mps", self.walker_speed_mps, 0.0)
        require_range("expert.walker_turn_std_radps", self.walker_turn_std_radps, 0.0)


@dataclass
class GraphParams:
    """Interaction rules I_i (directed: i takes j into its action), recomputed every step."""

    radius_m: float = 1.6            # range rule
    k_nearest: int = 2               # K-nearest rule
    detection_range_m: float = 3.0   # vision rule: farther robots are not seen

    def validate(self, max_agents: int | None = None) -> None:
        require_range("graph.radius_m", self.radius_m, 0.0, lo_open=True)
        require_range("graph.detection_range_m", self.detection_range_m, 0.0, lo_open=True)
        if not isinstance(self.k_nearest, int) or self.k_nearest < 1:
            raise ConfigError("graph.k_nearest", self.k_nearest, "an integer >= 1")
        if max_agents is not None and self.k_nearest >= max_agents:
            raise ConfigError("graph.k_nearest", self.k_nearest,
                              f"an integer < number of agents ({max_agents}): K >= N leaves no choice")


@dataclass
class ScenarioParams:
    """Which world to build.

    flocking:   N agents (uniform in [min_agents, max_agents]) placed uniformly in an
                area_m x area_m square, agent 0 the leader (pattern drawn per simulation),
                the rest followers; graph rule drawn evenly from `rules`.
    two_groups: the robot experiment, 5 robots: group I = leader 0 on a predefined
                path + followers 1, 2 (fully connected), group II = random walkers 3, 4
                confined to their own area; nobody interacts across groups.
    """

    name: str = "flocking"
    min_agents: int = 3
    max_agents: int = 9
    area_m: float = 6.0
    min_start_separation_m: float = 0.4
    rules: tuple = GRAPH_RULES
    leader_patterns: tuple = LEADER_PATTERNS
    two_groups_leader_pattern: str = "circle"
    two_groups_walkers: int = 2                # two_groups: random walkers in group II (0-2)
    walker_area_center_m: tuple = (0.0, 3.9)   # two_groups: centre of group II's area
    walker_area_half_m: tuple = (1.5, 0.7)     # two_groups: half extents of group II's area
    # (each walker wanders in its own part of it, side by side: they do not interact, so
    # they must not share ground)
    destination_m: tuple | None = None         # optional common destination of followers

    def validate(self) -> None:
        require_choice("scenario", self.name, SCENARIOS)
        if self.name == "two_groups":
            require_choice("two_groups_leader_pattern", self.two_groups_leader_pattern, LEADER_PATTERNS)
            if self.two_groups_walkers not in (0, 1, 2):
                raise ConfigError("two_groups_walkers", self.two_groups_walkers,
                                  "0, 1 or 2 (two_groups has 3 + walkers = 3..5 robots)")
            return
        if not isinstance(self.min_agents, int) or self.min_agents < 2:
            raise ConfigError("agents", self.min_agents, "at least 2 agents (a leader and a follower)")
        if not isinstance(self.max_agents, int) or self.max_agents < self.min_agents:
            raise ConfigError("agents", f"{self.min_agents}-{self.max_agents}",
                              "a range lo-hi with 2 <= lo <= hi")
        require_range("area_m", self.area_m, 0.0, lo_open=True)
        require_range("min_start_separation_m", self.min_start_separation_m, 0.0)
        for r in self.rules:
            require_choice("rules", r, GRAPH_RULES)
        if not self.rules:
            raise ConfigError("rules", self.rules, "at least one of " + ", ".join(GRAPH_RULES))
        for p in self.leader_patterns:
            require_choice("leader_patterns", p, LEADER_PATTERNS)

    @property
    def agent_range(self) -> tuple[int, int]:
        if self.name == "two_groups":
            return (3 + self.two_groups_walkers,) * 2
        return (self.min_agents, self.max_agents)


@dataclass
class SimParams:
    dt_s: float = 1.0 / 30.0         # integration step (30 Hz)
    robot: RobotParams = field(default_factory=RobotParams)
    expert: ExpertParams = field(default_factory=ExpertParams)
    graph: GraphParams = field(default_factory=GraphParams)
    scenario: ScenarioParams = field(default_factory=ScenarioParams)

    def validate(self) -> "SimParams":
        require_range("dt_s", self.dt_s, 0.0, 1.0, lo_open=True)
        self.robot.validate()
        self.expert.validate()
        self.scenario.validate()
        self.graph.validate(self.scenario.agent_range[0] if "knn" in self.active_rules() else None)
        return self

    def active_rules(self) -> tuple:
        return ("groups",) if self.scenario.name == "two_groups" else tuple(self.scenario.rules)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def parse_agent_range(text: str) -> tuple[int, int]:
    """'3-9' -> (3, 9); '5' -> (5, 5)."""
    try:
        if "-" in text:
            lo, hi = (int(x) for x in text.split("-", 1))
        else:
            lo = hi = int(text)
    except ValueError:
        raise ConfigError("agents", text, "an integer N or a range lo-hi such as 3-9") from None
    return lo, hi


def world_params(scenario: str, robots: int, dt_s: float = 1.0 / 30.0, rules: tuple | None = None,
                 area_m: float | None = None) -> SimParams:
    """The world sim_node runs for `scenario` with `robots` robots (and what an offline
    replay of that run must rebuild: cbc_policy.perception_eval).  flocking only: `rules`, the
    graph rules drawn from (default all of GRAPH_RULES), and `area_m`, the side of the start
    square (default ScenarioParams.area_m); two_groups has its own graph and start."""
    params = SimParams(dt_s=dt_s)
    params.scenario.name = scenario
    if scenario == "two_groups":
        if not 3 <= robots <= 5:
            raise ConfigError("robots", robots, "3, 4 or 5 for two_groups (group I of 3 + 0-2 walkers)")
        params.scenario.two_groups_walkers = robots - 3
    else:
        params.scenario.min_agents = params.scenario.max_agents = robots
        if rules is not None:
            params.scenario.rules = tuple(rules)
        if area_m is not None:
            params.scenario.area_m = float(area_m)
    return params
