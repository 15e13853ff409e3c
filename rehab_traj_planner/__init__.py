"""Patient-specific minimum-torque reaching trajectories for planar rehab robots."""

from rehab_traj_planner.model.patient import load_patient
from rehab_traj_planner.planning import plan_reach, PlanningError, PlanningTimeout

__all__ = ['load_patient', 'plan_reach', 'PlanningError', 'PlanningTimeout']
