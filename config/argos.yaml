# The model as the authors' ARGoS experiment ran it. Published t_f are in kilo-ticks / 32.
profile: argos
robots: 20
trial_length_s: 3000.0
kilo_ticks_per_s: 31
step_s: 0.1                     # 10 Hz; kilo-ticks advance 3.1 per step, fraction carried
segment_end: after              # a segment ends at the first step with kilo_ticks > start + D
arena_radius_m: 0.47
wall_segments: 50               # the authors' 50 wall boxes: a 50-gon, faces at arena_radius_m
body_radius_m: 0.0165
body_offset_m: 0.0092
wheel_base_m: 0.025
straight_speed_m_per_s: 0.01
turn_rate_deg_per_s: 45.0
turn_duration: argos_160        # turn for (|theta| / pi) * 160 kilo-ticks (executes about 1.29 theta)
turn_kilo_ticks_per_pi: 160
wheel_bias_mean_m_per_s: 0.00015
wheel_bias_sd_m_per_s: 0.0027
wheel_speed_factor_sd: 0.0001    # factor 1 + sd * z per wheel and step; z from a 4096-level normal grid
target_is_obstacle: true
target_obstacle_radius_m: 0.021
target_placement: radius_uniform
target_wall_margin_m: 0.025
detection: beacon               # distance + N(0, noise) <= range, when the target transmits
detection_range_m: 0.10
detection_noise_sd_m: 0.005
beacon_period_kilo_ticks: 32
start_placement: argos_spacing  # radius U(0, R), nearest robot/target farther than U(min, max)
start_spacing_min_m: 0.08
start_spacing_max_m: 0.25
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
target_friction_coefficient: 0.25 # robot-target ring: a static cylinder, as the wall
compat: none                      # original-code: the authors' defects, on purpose (README)
