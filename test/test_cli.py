"""The command line: plan, field and identify, their JSON, and their errors."""

import json
import math
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
from rehab_traj_planner.cli import main
from rehab_traj_planner.model.identification import (default_hold_postures, holding_torque,
                                                     write_holds_csv)
from rehab_traj_planner.model.patient import FLEXOR_TIGHTNESS, load_patient
from rehab_traj_planner.model.postures import DURATION_INTERCEPT, DURATION_SLOPE, reach_distance

ROOT = Path(__file__).resolve().parents[1]
TIGHT = str(ROOT / 'config' / 'patients' / 'flexor_tightness.yaml')
TIGHT_LEFT = str(ROOT / 'config' / 'patients' / 'flexor_tightness_left.yaml')


def run_json(capsys, *argv):
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_plan_json_has_the_plan_fields_in_si_units(capsys):
    plan = run_json(capsys, 'plan', 'S1', 'T1', '--json', '--patient', TIGHT)
    assert plan['duration'] == 0.72 and plan['patient'] == 'flexor_tightness'
    assert plan['t'][-1] == 0.72 and len(plan['t']) == 73
    assert plan['q'][0] == pytest.approx([math.radians(110.0), math.radians(90.0)])
    assert plan['q'][-1] == pytest.approx([math.radians(95.0), math.radians(25.0)])
    for key in ('qd', 'qdd', 'tau', 'hand'):
        assert np.shape(plan[key]) == (73, 2)
    assert plan['converged'] and plan['cost'] > 0.0 and plan['iterations'] > 0
    assert set(plan['metrics']) >= {'nc', 'mxc', 'mdc', 'tc', 'w', 'peak_time_percent'}
    detour = plan['detour']
    assert len(detour['max_overshoot']) == 2 and min(detour['max_overshoot']) >= 0.0
    assert detour['path_length_ratio'] == pytest.approx(plan['metrics']['nc'], rel=1e-12)
    assert 0.0 < detour['dwell_fraction'] < 1.0


def test_plan_accepts_degrees_and_uses_the_fitted_duration_law(capsys):
    plan = run_json(capsys, 'plan', '30,80', '60,40', '--json', '--rate', '50')
    start, goal = np.radians([30.0, 80.0]), np.radians([60.0, 40.0])
    law = DURATION_INTERCEPT + DURATION_SLOPE * reach_distance(start, goal)
    assert plan['duration'] == pytest.approx(law)
    assert plan['t'][1] == pytest.approx(0.02)


def test_plan_text_output(capsys):
    assert main(['plan', 'S2', 'T1', '--cost', 'jerk', '--rate', '1000']) == 0
    out = capsys.readouterr().out
    assert 'S2 -> T1' in out and 'NC 1.0000' in out and 'at 50.0 %' in out
    # The straight minimum-jerk line: no overshoot, the straight length, 11.9 % dwelling
    # (v < 5 % of the peak while T (1 - T) < sqrt(0.05) / 4 for eq. (21)'s profile).
    assert 'overshoot shoulder 0.0 deg, elbow 0.0 deg  path length ratio 1.000  dwell 11.9%' \
        in out


def test_field_json_matches_the_notes(capsys):
    field = run_json(capsys, 'field', '--patient', TIGHT, '--json')
    values = np.array(field['static_field'])
    assert values.shape == (len(field['th1']), len(field['th2']))
    assert field['th1'][0] == pytest.approx(math.radians(-20.0), abs=1e-6)
    assert values[0, 0] == pytest.approx(18.5, abs=0.05)
    assert values.min() == 0.0


@pytest.mark.parametrize('argv, message', [
    (['plan', 'S1', 'X9'], "posture 'X9' is neither"),
    (['plan', 'S1', '200,10'], 'goal: shoulder 200 deg is outside'),
    (['plan', 'S1', 'T1', '--duration', '-1'], 'duration must be between'),
    (['plan', 'S1', 'T1', '--patient', 'missing.yaml'], 'cannot read patient file'),
])
def test_errors_exit_non_zero_with_a_one_line_reason(argv, message):
    proc = subprocess.run([sys.executable, '-m', 'rehab_traj_planner', *argv],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode != 0 and proc.stdout == ''
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]


def test_a_negative_shoulder_angle_is_a_posture_not_an_option(capsys):
    plan = run_json(capsys, 'plan', 'S2', '-20,0', '--json')
    assert plan['q'][-1] == pytest.approx([math.radians(-20.0), 0.0])


def test_left_arm_plan_json_mirrors_the_hand_only(capsys):
    right = run_json(capsys, 'plan', 'S1', 'T3', '--json', '--patient', TIGHT)
    left = run_json(capsys, 'plan', 'S1', 'T3', '--json', '--patient', TIGHT_LEFT)
    assert left['q'] == right['q'] and left['tau'] == right['tau']
    assert np.array(left['hand']) == pytest.approx(np.array(right['hand']) * [-1.0, 1.0])


def test_identify_prints_the_table_and_writes_a_loadable_profile(tmp_path, capsys):
    q = default_hold_postures(FLEXOR_TIGHTNESS)
    tau = holding_torque(FLEXOR_TIGHTNESS, q) + np.random.default_rng(5).normal(0, 0.1, q.shape)
    holds, out = tmp_path / 'holds.csv', tmp_path / 'profile.yaml'
    write_holds_csv(holds, q, tau)
    assert main(['identify', str(holds), '--out', str(out), '--name', 'anna']) == 0
    text = capsys.readouterr().out
    assert 'muscles.l0_scale[0]' in text and '+-' in text and 'residual RMS' in text
    assert 'warning: posterior deltoid' in text
    profile = load_patient(out)
    assert profile.name == 'anna' and profile.muscles_enabled == FLEXOR_TIGHTNESS.muscles_enabled
    assert np.array(profile.l0_scale)[[0, 2, 4]] == pytest.approx([0.9] * 3, abs=0.01)
    fit = run_json(capsys, 'identify', str(holds), '--json')
    assert fit['identifiable']['muscles.l0_scale[0]'] and fit['out'] is None
    assert fit['uncertainty']['muscles.l0_scale[0]'] < 0.01
