"""
Patient profiles: arm, passive muscles, safety envelope and assistance.

A profile is a flat mapping of ROS 2 parameter names to values. The same
names are used by the planner node and by the YAML files in config/patients,
which are ROS 2 parameter files. PARAMETERS is the one schema both use.
"""

from dataclasses import dataclass, field
import functools
import math

import numpy as np

from rehab_traj_planner.model.arm import arm_from_anthropometry, ArmParameters, SIDES, TABLE1
from rehab_traj_planner.model.muscles import N_MUSCLES, PAPER_F0, PassiveMuscles


@dataclass(frozen=True)
class ParameterSpec:
    """One patient parameter: its ROS type, default, bounds and meaning."""

    name: str
    kind: str            # 'double', 'string', 'double[]', 'bool[]'
    default: object
    description: str
    size: int = 0        # array length, 0 for scalars
    minimum: float = -math.inf
    maximum: float = math.inf
    exclusive_minimum: bool = False
    choices: tuple = ()  # the allowed values of a string, () for any


_D = math.radians
PARAMETERS = (
    ParameterSpec('patient_name', 'string', 'normal', 'Label of this patient profile.'),
    ParameterSpec('arm.height', 'double', 0.0,
                  'Body height, m. 0 uses arm.length/mass/com/inertia; > 0 derives the '
                  'segments from de Leva (1996) with arm.body_mass and arm.sex.',
                  minimum=0.0, maximum=2.5),
    ParameterSpec('arm.body_mass', 'double', 80.0, 'Body mass, kg (with arm.height > 0).',
                  minimum=20.0, maximum=250.0),
    ParameterSpec('arm.sex', 'string', 'male', "'male' or 'female' (with arm.height > 0)."),
    ParameterSpec('arm.side', 'string', 'right',
                  "'right' (the paper's) or 'left'. Joint angles keep their anatomical meaning "
                  '(flexion positive) on both sides; the left hand x is the right one mirrored.'),
    ParameterSpec('arm.length', 'double[]', list(TABLE1.length),
                  'Link lengths L1, L2 (shoulder-elbow, elbow-fingertip), m. Table 1.', 2,
                  0.0, 1.0, True),
    ParameterSpec('arm.mass', 'double[]', list(TABLE1.mass), 'Link masses, kg. Table 1.', 2,
                  0.0, 50.0, True),
    ParameterSpec('arm.com', 'double[]', list(TABLE1.com),
                  'Centre of mass from the proximal joint, m. Table 1.', 2, 0.0, 1.0, True),
    ParameterSpec('arm.inertia', 'double[]', list(TABLE1.inertia),
                  'Moment of inertia about the COM, kg m^2. Table 1.', 2, 0.0, 5.0, True),
    ParameterSpec('arm.damping', 'double[]', [0.74, 0.10, 0.10, 0.82],
                  'Joint viscosity [b11, b12, b21, b22], N m s. Eq. (16).', 4, -10.0, 10.0),
    ParameterSpec('muscles.enabled', 'bool[]', [False] * N_MUSCLES,
                  'Which passive muscles are modelled: pectoralis major, posterior deltoid, '
                  'brachialis, triceps lateral head, biceps, triceps long head.', N_MUSCLES),
    ParameterSpec('muscles.l0_scale', 'double[]', [1.0] * N_MUSCLES,
                  'Nominal length l0 as a fraction of l0,normal (0.9 = tightness), '
                  'same muscle order.', N_MUSCLES, 0.0, 2.0, True),
    ParameterSpec('muscles.f0', 'double[]', list(PAPER_F0),
                  'Nominal passive force F0 of eq. (12), N, same muscle order. Table 3.',
                  N_MUSCLES, 0.0, 5000.0),
    ParameterSpec('muscles.k_sh', 'double', 1.0, 'Shape factor K_sh of eq. (12). Table 2.',
                  minimum=0.0, maximum=10.0, exclusive_minimum=True),
    ParameterSpec('range_of_motion.lower', 'double[]', [_D(-20.0), 0.0],
                  'Lowest shoulder and elbow angle this patient may reach, rad.', 2,
                  -math.pi, math.pi),
    ParameterSpec('range_of_motion.upper', 'double[]', [_D(120.0), _D(135.0)],
                  'Highest shoulder and elbow angle this patient may reach, rad.', 2,
                  -math.pi, math.pi),
    ParameterSpec('max_joint_velocity', 'double[]', [2.0 * math.pi, 2.0 * math.pi],
                  'Largest joint speed a plan may command, rad/s.', 2, 0.0, 50.0, True),
    ParameterSpec('max_excursion', 'double', _D(30.0),
                  'Furthest a joint may go beyond the interval between its start and goal '
                  'angles, rad; 0 turns the limit off (the range of motion still holds).',
                  minimum=0.0, maximum=2.0 * math.pi),
    ParameterSpec('hand_corridor', 'double', 0.0,
                  'Furthest the hand may stray from the straight start-goal line, m '
                  "(a therapist's virtual channel); 0 turns it off.",
                  minimum=0.0, maximum=2.0),
    ParameterSpec('boundary_acceleration', 'string', 'free',
                  "'free' (the paper) or 'zero': zero joint acceleration at both ends, so "
                  'torque and assistance start and end without a step.',
                  choices=('free', 'zero')),
    ParameterSpec('assistance.voluntary_capacity', 'double[]', [4.0, 3.0],
                  'Torque the patient can produce voluntarily at shoulder and elbow, N m.', 2,
                  0.0, 200.0),
    ParameterSpec('assistance.level', 'double', 1.0,
                  'Share of the torque deficit the robot supplies, 0..1.',
                  minimum=0.0, maximum=1.0),
    ParameterSpec('assistance.max_robot_torque', 'double[]', [15.0, 10.0],
                  "Robot's torque limit at shoulder and elbow, N m.", 2, 0.0, 500.0, True),
    ParameterSpec('assistance.forgetting_factor', 'double', 0.9,
                  'Emken et al. (2007) forgetting factor f of u_{k+1} = f u_k + g e_k, < 1.',
                  minimum=0.0, maximum=1.0),
    ParameterSpec('assistance.adaptation_gain', 'double', 20.0,
                  'Emken et al. (2007) error gain g, N m per rad of tracking error.',
                  minimum=0.0, maximum=1000.0),
)
PARAMETER_SPECS = {spec.name: spec for spec in PARAMETERS}
PATIENT_GROUPS = ('arm.', 'muscles.', 'range_of_motion.', 'assistance.')
POSTURE_SLACK = 1e-9   # rad of round-off accepted at a range-of-motion bound


def _is_patient_key(name):
    return name in PARAMETER_SPECS or name.startswith(PATIENT_GROUPS)


def _check_value(spec, value):
    """Coerce one parameter value to its type or raise ValueError with the reason."""
    name = spec.name
    if spec.kind == 'string':
        if not isinstance(value, str):
            raise ValueError(f'{name} must be a string, got {value!r}')
        if spec.choices and value not in spec.choices:
            raise ValueError(f"{name} must be one of {', '.join(spec.choices)}, got {value!r}")
        return value
    if spec.kind == 'bool[]':
        values = list(value) if isinstance(value, (list, tuple, np.ndarray)) else None
        if values is None or not all(isinstance(v, (bool, np.bool_)) for v in values):
            raise ValueError(f'{name} must be a list of {spec.size} booleans, got {value!r}')
        if len(values) != spec.size:
            raise ValueError(f'{name} must have {spec.size} entries, got {len(values)}')
        return [bool(v) for v in values]
    scalar = spec.kind == 'double'
    values = [value] if scalar else value
    if isinstance(values, (str, bytes)) or not isinstance(values, (list, tuple, np.ndarray)):
        raise ValueError(f'{name} must be a list of {spec.size} numbers, got {value!r}')
    if not all(isinstance(v, (int, float, np.floating, np.integer))
               and not isinstance(v, (bool, np.bool_)) for v in values):
        raise ValueError(f'{name} must be numeric, got {value!r}')
    if not scalar and len(values) != spec.size:
        raise ValueError(f'{name} must have {spec.size} entries, got {len(values)}')
    out = [float(v) for v in values]
    for i, v in enumerate(out):
        where = name if scalar else f'{name}[{i}]'
        if not math.isfinite(v):
            raise ValueError(f'{where} must be finite, got {v}')
        low_bad = v <= spec.minimum if spec.exclusive_minimum else v < spec.minimum
        if low_bad or v > spec.maximum:
            bound = '>' if spec.exclusive_minimum else '>='
            raise ValueError(f'{where} = {v:g} is out of range: it must be {bound} '
                             f'{spec.minimum:g} and <= {spec.maximum:g}')
    return out[0] if scalar else out


@dataclass(frozen=True)
class Patient:
    """A validated patient profile. Build it with patient_from_parameters()."""

    name: str
    arm: ArmParameters
    muscles_enabled: tuple
    l0_scale: tuple
    f0: tuple
    k_sh: float
    rom_lower: np.ndarray
    rom_upper: np.ndarray
    max_joint_velocity: np.ndarray
    max_excursion: float
    hand_corridor: float
    boundary_acceleration: str
    voluntary_capacity: np.ndarray
    assistance_level: float
    max_robot_torque: np.ndarray
    forgetting_factor: float
    adaptation_gain: float
    parameters: dict = field(repr=False, compare=False, default_factory=dict)

    @functools.cached_property
    def muscles(self):
        """Return the enabled passive muscles, or None when none is modelled."""
        if not any(self.muscles_enabled):
            return None
        return PassiveMuscles.build(self.arm, self.muscles_enabled, self.l0_scale, self.f0,
                                    self.k_sh)

    def check_posture(self, q, what='posture'):
        """
        Return a posture inside this patient's range of motion, or raise ValueError.

        A posture within POSTURE_SLACK of a bound (round-off, e.g. from inverse
        kinematics of a hand point on the boundary) is moved onto the bound.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (2,) or not np.all(np.isfinite(q)):
            raise ValueError(f'{what} must be two finite joint angles in rad, got {q.tolist()}')
        for i, joint in enumerate(('shoulder', 'elbow')):
            lower, upper = self.rom_lower[i], self.rom_upper[i]
            if not (lower - POSTURE_SLACK <= q[i] <= upper + POSTURE_SLACK):
                bound = lower if q[i] < lower else upper
                raise ValueError(
                    f'{what}: {joint} {_degrees_apart(q[i], bound)} deg is outside this '
                    f"patient's range {math.degrees(lower):.0f}..{math.degrees(upper):.0f} deg")
        return np.clip(q, self.rom_lower, self.rom_upper)


def _degrees_apart(angle, bound):
    """Format an angle in degrees with the fewest decimals that tell it from ``bound``."""
    value, limit = math.degrees(angle), math.degrees(bound)
    for decimals in range(5):
        if round(value, decimals) != round(limit, decimals):
            break
    return f'{value:.{decimals}f}'


def default_parameters():
    """Return the flat parameter mapping of the paper's normal arm."""
    return {spec.name: (list(spec.default) if isinstance(spec.default, list) else spec.default)
            for spec in PARAMETERS}


def patient_from_parameters(values):
    """Validate a flat parameter mapping (missing names take defaults) into a Patient."""
    params = default_parameters()
    for name, value in values.items():
        if name not in PARAMETER_SPECS:
            if _is_patient_key(name):
                raise ValueError(f'unknown patient parameter {name!r}')
            continue
        params[name] = _check_value(PARAMETER_SPECS[name], value)
    lower = np.array(params['range_of_motion.lower'])
    upper = np.array(params['range_of_motion.upper'])
    for i, joint in enumerate(('shoulder', 'elbow')):
        if lower[i] >= upper[i]:
            raise ValueError(f'range_of_motion: {joint} lower {math.degrees(lower[i]):.1f} deg '
                             f'must be below upper {math.degrees(upper[i]):.1f} deg')
    if lower[1] < 0.0 or upper[1] > math.pi:
        raise ValueError('range_of_motion: the elbow must stay within 0..180 deg of flexion')
    if params['arm.side'] not in SIDES:
        raise ValueError(f"arm.side must be 'right' or 'left', got {params['arm.side']!r}")
    if params['assistance.forgetting_factor'] >= 1.0:
        raise ValueError('assistance.forgetting_factor must be < 1 so old assistance fades')
    damping = np.reshape(params['arm.damping'], (2, 2))
    if abs(damping[0, 1] - damping[1, 0]) > 1e-12:
        raise ValueError(f'arm.damping must be symmetric (b12 = b21, a viscous joint damping), '
                         f'got b12 = {damping[0, 1]:g}, b21 = {damping[1, 0]:g} N m s')
    if params['arm.height'] > 0.0:
        try:
            arm = arm_from_anthropometry(params['arm.height'], params['arm.body_mass'],
                                         params['arm.sex'], damping=params['arm.damping'],
                                         side=params['arm.side'])
        except ValueError as err:
            raise ValueError(f'arm.height, arm.body_mass, arm.sex: {err}') from None
    else:
        arm = ArmParameters(length=tuple(params['arm.length']), mass=tuple(params['arm.mass']),
                            com=tuple(params['arm.com']), inertia=tuple(params['arm.inertia']),
                            damping=tuple(params['arm.damping']), side=params['arm.side'])
    return Patient(
        name=params['patient_name'], arm=arm,
        muscles_enabled=tuple(params['muscles.enabled']),
        l0_scale=tuple(params['muscles.l0_scale']), f0=tuple(params['muscles.f0']),
        k_sh=params['muscles.k_sh'], rom_lower=lower, rom_upper=upper,
        max_joint_velocity=np.array(params['max_joint_velocity']),
        max_excursion=params['max_excursion'], hand_corridor=params['hand_corridor'],
        boundary_acceleration=params['boundary_acceleration'],
        voluntary_capacity=np.array(params['assistance.voluntary_capacity']),
        assistance_level=params['assistance.level'],
        max_robot_torque=np.array(params['assistance.max_robot_torque']),
        forgetting_factor=params['assistance.forgetting_factor'],
        adaptation_gain=params['assistance.adaptation_gain'], parameters=params)


def flatten_parameters(tree, prefix=''):
    """Flatten nested YAML mappings into dotted ROS 2 parameter names."""
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(flatten_parameters(value, name + '.'))
        else:
            flat[name] = value
    return flat


def read_parameter_file(path, node_name='rehab_traj_planner'):
    """Read the flat parameters of one node from a ROS 2 parameter file."""
    import yaml
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as err:
        raise ValueError(f'cannot read patient file {path}: {err.strerror}') from None
    except yaml.YAMLError as err:
        raise ValueError(f'patient file {path} is not valid YAML: {err}') from None
    if not isinstance(document, dict):
        raise ValueError(f'patient file {path} is not a ROS 2 parameter file')
    for key in (node_name, '/' + node_name, '/**'):
        section = document.get(key)
        if isinstance(section, dict) and isinstance(section.get('ros__parameters'), dict):
            return flatten_parameters(section['ros__parameters'])
    raise ValueError(f"patient file {path} has no '{node_name}: ros__parameters:' (or '/**') "
                     'section')


def write_parameter_file(path, values, comment=''):
    """
    Write a complete patient profile as a ROS 2 parameter file for any node (``/**``).

    ``values`` is a flat mapping (missing names take defaults); it is
    validated first, and written in PARAMETERS order, nested by group, so
    that load_patient and ``--params-file`` read it back. ``comment`` lines
    head the file.
    """
    import yaml
    patient = patient_from_parameters(values)
    tree = {}
    for spec in PARAMETERS:
        *groups, leaf = spec.name.split('.')
        node = tree
        for group in groups:
            node = node.setdefault(group, {})
        node[leaf] = patient.parameters[spec.name]
    text = yaml.safe_dump({'/**': {'ros__parameters': tree}}, default_flow_style=None,
                          sort_keys=False, width=100)
    head = ''.join(f'# {line}\n' if line else '#\n' for line in comment.splitlines())
    try:
        with open(path, 'w', encoding='utf-8') as stream:
            stream.write(head + text)
    except OSError as err:
        raise ValueError(f'cannot write patient file {path}: {err.strerror}') from None
    return patient


def load_patient(yaml_path):
    """Load a patient profile from a ROS 2 parameter file (config/patients/*.yaml)."""
    params = read_parameter_file(yaml_path)
    try:
        return patient_from_parameters(params)
    except ValueError as err:
        raise ValueError(f'{yaml_path}: {err}') from None


NORMAL = patient_from_parameters({})
FLEXOR_TIGHTNESS = patient_from_parameters({
    'patient_name': 'flexor_tightness',
    'muscles.enabled': [True, False, True, False, True, False],
    'muscles.l0_scale': [0.9, 1.0, 0.9, 1.0, 0.9, 1.0]})
