"""The planner node's own parameters (NODE_PARAMETERS) and their validated snapshot."""

from dataclasses import dataclass
import math

from rehab_traj_planner.planning import SOLVERS
from rehab_traj_planner.ros.conversions import python_value
from rehab_traj_planner.solvers.problem import COSTS

MIN_DURATION = 0.05      # s, plan_reach's shortest reach
MIN_OUTPUT_RATE = 20.0   # Hz, see the output_rate description
GRADIENT_COSTS = ('torque', 'jerk')   # the gradient solver's cost; jerk is a closed form

# name: (default, kind, description, minimum, maximum, read_only)
NODE_PARAMETERS = {
    'joint_names': (['shoulder', 'elbow'], 'string[]',
                    'Names of the shoulder and elbow joints in JointTrajectory and joint_states.',
                    -math.inf, math.inf, True),
    'frame_id': ('shoulder', 'string',
                 'Frame of the request and path hand positions: the shoulder frame (x, y in m).',
                 -math.inf, math.inf, True),
    'default_duration': (0.0, 'double',
                         'Reach duration, s, when the request stamps give none; 0 uses Table 5 '
                         '(its duration for a paper reach, else the law fitted to it). '
                         'Otherwise 0.05..20 s, the durations the planner can plan: values '
                         'between 0 and 0.05 s are rejected.',
                         0.0, 20.0, False),
    'output_rate': (100.0, 'double',
                    'Sample rate of the published trajectory and path, Hz, at least 20: a '
                    'joint_trajectory_controller interpolates between the published samples '
                    'with splines, and between samples much further apart the interpolated '
                    "motion can overshoot the patient's range of motion that the plan itself "
                    'keeps.',
                    MIN_OUTPUT_RATE, 1000.0, False),
    'output_effort': (True, 'bool',
                      'Fill JointTrajectory effort with the assist-as-needed robot torque; false '
                      'for a position-only controller, which rejects effort.',
                      -math.inf, math.inf, False),
    'solver': ('fast', 'string',
               "Optimal-control solver: 'fast' or 'gradient' (the paper's, Appendix B). The "
               "gradient algorithm implements the 'torque' cost only: with it, cost 'jerk' (a "
               "closed form, no solver needed) is accepted and 'torque_change' is rejected.",
               -math.inf, math.inf, False),
    'cost': ('torque', 'string',
             "Cost: 'torque' (the paper's), 'torque_change' (solver 'fast' only) or 'jerk' "
             '(the minimum-jerk hand path, a closed form for either solver).',
             -math.inf, math.inf, False),
    'start_velocity_tolerance': (0.1, 'double',
                                 'Largest joint speed, rad/s, at which a start from '
                                 'joint_states still counts as at rest.', 0.0, 10.0, False),
    'adaptation_key_tolerance': (0.02, 'double',
                                 'Two requests are the same reach for the adaptation when '
                                 'their start and goal joints agree within this, rad.',
                                 0.0, 0.5, False),
    'planning_time_limit': (0.25, 'double',
                            'Longest a solve may take, s; a request not solved in time fails '
                            'with ERROR "no plan within ... s" and publishes nothing. 0: no '
                            'limit.', 0.0, 60.0, False),
    'joint_state_timeout': (0.5, 'double',
                            'Oldest joint_states (by receipt time), s, a start from the '
                            "arm's current posture may use; older ones are refused.",
                            0.001, 60.0, False),
    'lock_safety_limits': (False, 'bool',
                           'Make the safety limits read-only for the life of the node: '
                           'range_of_motion.lower/upper, max_joint_velocity, max_excursion, '
                           'hand_corridor and assistance.max_robot_torque (those the profile '
                           'has). Set at start-up only.', -math.inf, math.inf, True),
    'managed': (False, 'bool',
                'Run as a lifecycle (managed) node: configure, activate, deactivate, cleanup '
                'and shutdown through lifecycle_msgs services. Set at start-up only.',
                -math.inf, math.inf, True),
}
SETTINGS_DOUBLES = ('default_duration', 'output_rate', 'start_velocity_tolerance',
                    'adaptation_key_tolerance', 'planning_time_limit', 'joint_state_timeout')


@dataclass(frozen=True)
class Settings:
    """The node's own parameters, validated; one immutable snapshot."""

    joint_names: tuple
    frame_id: str
    default_duration: float
    output_rate: float
    output_effort: bool
    solver: str
    cost: str
    start_velocity_tolerance: float
    adaptation_key_tolerance: float
    planning_time_limit: float
    joint_state_timeout: float

    @classmethod
    def from_values(cls, values):
        """Validate a mapping of node parameter values; raise ValueError with the reason."""
        names = tuple(python_value(values['joint_names']))
        if len(names) != 2 or len(set(names)) != 2 or not all(names):
            raise ValueError(f'joint_names must be two different names, got {list(names)}')
        if not values['frame_id']:
            raise ValueError('frame_id must not be empty')
        if values['solver'] not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, "
                             f"got '{values['solver']}'")
        if values['cost'] not in COSTS:
            raise ValueError(f"cost must be one of {', '.join(COSTS)}, got '{values['cost']}'")
        if values['solver'] == 'gradient' and values['cost'] not in GRADIENT_COSTS:
            raise ValueError(f"solver 'gradient' implements the 'torque' cost (and 'jerk' is a "
                             f"closed form), not '{values['cost']}': use solver 'fast' for it")
        for name in SETTINGS_DOUBLES:
            value = values[name]
            low, high = NODE_PARAMETERS[name][3:5]
            if not (math.isfinite(value) and low <= value <= high):
                raise ValueError(f'{name} = {value} must be in [{low:g}, {high:g}]')
        if 0.0 < values['default_duration'] < MIN_DURATION:
            raise ValueError(f"default_duration = {values['default_duration']:g} s is too short: "
                             f'0 (Table 5) or {MIN_DURATION:g}..20 s')
        doubles = {name: float(values[name]) for name in SETTINGS_DOUBLES}
        return cls(joint_names=names, frame_id=values['frame_id'],
                   output_effort=bool(values['output_effort']), solver=values['solver'],
                   cost=values['cost'], **doubles)
