# The model as the paper's text states it (the default profile). See shared MODEL.md.
# Keys that act only in other modes (the beacon's noise and period, the start spacing, the
# obstacle target's radius, argos_160's ticks per pi) are left out: set where they have no
# effect, they are refused. The target is a disk robots pass over; "found" is detection_range_m.
profile: paper
robots: 20
trial_length_s: 3000.0
kilo_ticks_per_s: 32
step_s: 0.03125                 # one kilo-tick per control/physics step
segment_end: exact              # a D-tick motion segment lasts exactly D steps (0 allowed)
arena_radius_m: 0.45
wall_segments: 0                # 0: a circle
body_radius_m: 0.0165
body_offset_m: 0.0092           # body centre ahead of the axle midpoint (the reference point)
wheel_base_m: 0.025
straight_speed_m_per_s: 0.01
turn_rate_deg_per_s: 45.0       # pivot on one wheel
turn_duration: exact_angle      # turn for |theta| / turn rate
wheel_bias_mean_m_per_s: 0.00015
wheel_bias_sd_m_per_s: 0.0027
wheel_speed_factor_sd: 0.0      # argos multiplies wheel speeds by N(1, sd) every step
target_is_obstacle: false
target_placement: area_uniform
target_wall_margin_m: 0.0
detection: proximity            # reference point within detection_range_m, checked every step
detection_range_m: 0.03
start_placement: area_uniform   # body inside the arena, no overlap, heading U(-pi, pi)
lmcrw_step_scale_kilo_ticks: 80
# Contacts as ARGoS dynamics2d (Chipmunk) solves them: each robot a rigid body driven by velocity
# servos toward its commanded motion, contacts by warm-started sequential impulses on the contact
# points' velocities, restitution 0, overlaps never pushed out (README, Contacts).
robot_mass_kg: 0.01
robot_moment_of_inertia_kg_m2: 6.29e-6   # about the wheel-axle point (the centre of gravity)
servo_max_force_n: 0.001          # the linear servo's cap (a vector: it also resists sideways motion)
servo_max_torque_n_m: 0.001       # the angular servo's cap
physics_substeps: 10              # physics steps per control step
collision_iterations: 10          # sequential-impulse iterations per physics step
wall_friction_coefficient: 0.25   # robot-wall: 2.5 x 0.1 (ARGoS static shapes)
robot_friction_coefficient: 6.25  # robot-robot: 2.5 x 2.5
compat: none                      # original-code: the authors' defects, on purpose (README)
