# The paper's flexor tightness arm (Fig. 10) on the LEFT side: muscles 1, 3, 5 at
# 0.9 l0,normal. Same joint angles, muscles and range of motion as flexor_tightness.yaml;
# the hand x of every request, path and figure is the right arm's negated.
# ROS 2 parameter file for any node (/**): --ros-args --params-file config/patients/flexor_tightness_left.yaml
/**:
  ros__parameters:
    patient_name: flexor_tightness_left
    # Arm segments: Table 1 (set arm.height > 0 to derive them from de Leva 1996).
    arm:
      height: 0.0          # m
      body_mass: 80.0      # kg
      sex: male
      side: left           # right (the paper's) or left
      length: [0.298, 0.419]      # m, shoulder-elbow, elbow-fingertip
      mass: [2.089, 1.912]        # kg
      com: [0.152, 0.181]         # m from the proximal joint
      inertia: [0.0159, 0.0257]   # kg m^2 about the COM
      damping: [0.74, 0.10, 0.10, 0.82]   # N m s, eq. (16)
    # Order: pectoralis major, posterior deltoid, brachialis, triceps lateral head,
    #        biceps, triceps long head.
    muscles:
      enabled: [true, false, true, false, true, false]
      l0_scale: [0.9, 1.0, 0.9, 1.0, 0.9, 1.0]
      f0: [120.0, 120.0, 120.0, 120.0, 100.0, 100.0]   # N, Table 3
      k_sh: 1.0
    # The paper's workspace: shoulder -20..120 deg, elbow 0..135 deg (in rad).
    range_of_motion:
      lower: [-0.3490658503988659, 0.0]
      upper: [2.0943951023931953, 2.356194490192345]
    max_joint_velocity: [6.283185307179586, 6.283185307179586]   # rad/s (360 deg/s)
    # No joint goes further than this beyond its start-goal interval; 0 = off.
    max_excursion: 0.5235987755982988   # rad (30 deg)
    hand_corridor: 0.0                  # m from the straight start-goal line; 0 = off
    boundary_acceleration: free         # 'free' (the paper) or 'zero' (no torque step)
    assistance:
      voluntary_capacity: [4.0, 3.0]   # N m the patient produces voluntarily
      level: 1.0                       # share of the deficit the robot supplies
      max_robot_torque: [15.0, 10.0]   # N m
      forgetting_factor: 0.9           # Emken et al. (2007) f
      adaptation_gain: 20.0            # Emken et al. (2007) g, N m/rad
