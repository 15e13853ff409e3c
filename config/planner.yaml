# The planner node's own parameters (the patient's are in config/patients/*.yaml).
# Load both: --ros-args --params-file config/planner.yaml
#            --params-file config/patients/normal.yaml
rehab_traj_planner:
  ros__parameters:
    joint_names: [shoulder, elbow]   # read-only: JointTrajectory and joint_states names
    frame_id: shoulder               # read-only: frame of request and path hand positions
    default_duration: 0.0            # s; 0 = Table 5 (its duration, else the fitted law),
                                     #   else 0.05..20
    output_rate: 100.0               # Hz, >= 20: sparser samples, interpolated by the
                                     #   controller, can overshoot the range of motion
    output_effort: true              # false for a position-only joint_trajectory_controller
    solver: fast                     # fast | gradient (the paper's, Appendix B; torque or
                                     #   jerk cost only)
    cost: torque                     # torque | torque_change (fast only) | jerk (closed form)
    start_velocity_tolerance: 0.1    # rad/s: a joint_states start faster than this is moving
    adaptation_key_tolerance: 0.02   # rad: start/goal match for the trial-to-trial adaptation
    planning_time_limit: 0.25        # s; a solve longer than this fails ERROR, publishes
                                     #   nothing; 0 = no limit
    joint_state_timeout: 0.5         # s: a start from older joint_states is refused
    lock_safety_limits: false        # read-only: true locks the range of motion, speed,
                                     #   excursion, corridor and robot torque limits
    managed: false                   # read-only: true runs the lifecycle (managed) node
    # ~/identify (static holds -> passive muscles, ros/identification.py):
    identify:
      apply: false                   # true: the identified profile becomes these parameters
      output_file: ''                # parameter file the identified profile is written to
      holds_file: ''                 # CSV (th1_deg,th2_deg,tau1,tau2) of the measured holds
      grid: [4, 4]                   # shoulder x elbow levels over the range of motion
      settle_time: 1.0               # s of robot time after arriving at a hold
      average_time: 0.5              # s of joint_states averaged per hold
      rest_velocity: 0.01            # rad/s: every averaged state at most this fast
      fit_f0: false                  # also fit F0 (else Table 3 / the profile's)
      timeout: 30.0                  # s of wall clock to wait for one hold
