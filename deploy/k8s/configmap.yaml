# The model parameter file, mounted at /etc/exoserve/params.toml (deployment.yaml: --config).
# These are the packaged defaults (exoserve/data/default.toml; tests/test_deploy.py checks they
# match). A lab's own file instead:
#   kubectl create configmap exoserve-params --from-file=params.toml=lab.toml \
#     --dry-run=client -o yaml | kubectl apply -f -
# then restart the pods (kubectl rollout restart deployment/exoserve): the file is read at start.
apiVersion: v1
kind: ConfigMap
metadata:
  name: exoserve-params
  labels: {app: exoserve}
data:
  params.toml: |
    # exoserve default parameters: the two-armed pneumatic-muscle exoskeleton of the source paper.
    #
    # Units: metres, kilograms, newtons, kPa; angles in DEGREES in this file (keys end in _deg),
    # radians everywhere else (API, library). Values marked ASSUMED are the project's own choice,
    # not the paper's (see docs/model.md); change them here, never in code.

    [robot]
    name = "exoserve-exo-2arm"
    base_link = "torso"
    gravity = 9.81                 # m/s^2, magnitude, along -z of the base frame
    shoulder_half_width = 0.20     # m, ASSUMED: shoulder centres at y = -0.20 (right), +0.20 (left)
    upper_arm_length = 0.286       # m, paper: shoulder centre -> elbow centre
    forearm_length = 0.370         # m, paper: elbow centre -> hand point E
    shoulder_mass = 0.437          # kg, paper: body 1
    upper_arm_mass = 0.594         # kg, paper: body 2
    elbow_mass = 0.364             # kg, paper: body 3
    forearm_mass = 0.434           # kg, paper: body 4
    joint_piece_radius = 0.04      # m, ASSUMED: bodies 1 and 3 are solid spheres of this radius (inertia only)
    effort_limit = 30.0            # N m, ASSUMED: URDF <limit effort>, informative only
    velocity_limit = 3.0           # rad/s, ASSUMED: URDF <limit velocity>, informative only

    [muscle]
    diameter = 0.016               # m, paper: maximum diameter D0
    nominal_length = 0.390         # m, paper: Ln
    min_length_ratio = 0.75        # ASSUMED: Lmin = 0.75 Ln (25 % maximum contraction)
    kappa0 = 1052.0                # N/m^2 per muscle, ASSUMED (about 10 N per muscle at p = 0, C = 0)
    kappa1 = 52.6                  # N/(kPa m^2) per muscle, ASSUMED (about 300 N per muscle at 600 kPa, C = 0)

    [pressure]
    min_kpa = 0.0                  # kPa, paper: supply range 0 ... 600 kPa
    max_kpa = 600.0                # kPa

    [limits]
    # What the planner accepts as input (requests outside get a 4xx). ASSUMED, practical bounds:
    max_hand_force = 1000.0        # N, largest |hand_force| (a bundle at 600 kPa pulls about 2 kN)
    min_target_stiffness = 1e-3    # N/m, softest stiffness a target may ask for
    max_target_stiffness = 1e7     # N/m, stiffest stiffness a target may ask for
    max_pressure_weight = 1e4      # kPa, largest pressure_weight of smooth (20 is the default; 1e4 is least pressure)

    [planning]
    # ASSUMED: weight rho [kPa] of the total pressure in the smooth objective
    # sum (p - p_prev)^2 + rho * sum p (kPa^2): without it, chained smooth plans drift to high
    # co-contraction (docs/model.md §6c gives the figures). 0 is the plain least change.
    smooth_pressure_weight = 20.0
    # ASSUMED: N m/rad, the least eigenvalue of the joint-space stiffness K = diag(Kq) + H that a
    # plan of the full model keeps (about 0.5 N/m at the hand): no plan sits on the edge of
    # instability, where the hand would be soft in some other direction.
    stability_margin = 0.2
    # ASSUMED: rad, the largest joint step between two points of a guided path of hand positions
    # (mode guide with hand): a larger step of the IK is a jump of the redundant joint, refused.
    guide_max_joint_step = 0.2
    # ASSUMED: s, the shortest time between two points of a guided path (mode guide): its joint
    # velocities and accelerations are finite differences of q over t, and points 1e-9 s apart
    # turned the angles' rounding (~1e-16 rad) into 10^3 N m of feedforward torque (10^23 at
    # 1e-20 s). 1 ms is a 1 kHz path; the VR frame is 11 ms.
    guide_min_interval = 0.001
    # ASSUMED: rad/s and rad/s^2, the fastest joint velocity and acceleration of a guided path (the
    # differences of q over t): beyond them the path is refused, naming the point. One 90 Hz sample
    # 0.2 rad off (a glitch) is ~810 rad/s^2 and swung the commands 1 -> 105 -> 2 kPa; a brisk
    # exercise (a minimum-jerk 1 rad move in 0.5 s) peaks at 3.8 rad/s and 23 rad/s^2.
    guide_max_joint_speed = 8.0
    guide_max_joint_acceleration = 100.0

    # The arm in motion, for `exoserve simulate` (docs/simulation.md). Every value here is ASSUMED:
    # no measurement of the device's friction, valves or users stands behind them.
    [dynamics]
    joint_damping = 0.3            # N m s/rad, ASSUMED: viscous damping of each joint (cables, bearings)
    step = 0.001                   # s: the simulation's fixed integration step (1 kHz)

    [valves]
    # Each bundle's pressure follows its command: dp/dt = clip((p_cmd - p)/time_constant, -max_rate, max_rate),
    # p kept in the supply range.
    time_constant = 0.03           # s, ASSUMED: a proportional valve on a bundle of seven muscles (tens of ms)
    max_rate = 3000.0              # kPa/s, ASSUMED: the fastest pressure change (a few thousand kPa/s)

    [user]
    # The user's hand X_u is coupled to the device's hand X: F_u = stiffness (X_u - X) + damping (dX_u - dX)/dt.
    stiffness = 2000.0             # N/m, ASSUMED: a human arm's impedance (1 ... 3 kN/m)
    damping = 30.0                 # N s/m, ASSUMED

    [controller]
    frame_rate = 90.0              # Hz, ASSUMED: one plan per VR frame
    sensor_delay = 0.0             # s, ASSUMED: age of the sensed pose when a plan starts
    predict_lookahead = 0.25       # 1, CHOSEN from the sweep in docs/simulation.md: predict looks ahead by this
                                   # fraction of (valve time constant + sensor delay + half a frame); 1: the whole lag
    intent_index = "tracked"       # render's intended motion indexed by the wearer's progress along the stretch,
                                   # read from the wearer's own hand (ASSUMED: a VR tracker on it, sensed with the
                                   # pose); "progress": estimated from the device's hand; "clock": by the time since
                                   # the start (docs/simulation.md)
    intent_lock_speed = 0.5        # 1, ASSUMED: a leg's intended time runs on by the clock once the hand's speed
                                   # falls below this fraction of the intended motion's (its ramp to the turn)
    reach_slack = 0.5              # kPa, ASSUMED: render keeps a plan that misses the lead's reach (what a command
                                   # in the supply range makes a frame's mean pressure) by less than this, and the
                                   # lead misses it by as much; further, the plan is made again within the reach
    posture_iterations = 8         # 1, ASSUMED: render's reference posture takes at most this many Gauss-Newton
                                   # steps a frame (2 were too few where it moves fast along the redundant motion)
    posture_tolerance = 1e-4       # rad, ASSUMED: ... and stops once a step moves no joint by more than this
    feedforward_share = 0.9        # 1, CHOSEN (docs/simulation.md): render feeds forward this share of the arm's
                                   # inverse dynamics of the intended motion; a margin against compensating more
                                   # than the arm's own dynamics, which puts energy into the wearer
    observer_reserve = 1.0         # 1, CHOSEN: render's passivity observer counts this many times the arm's
                                   # kinetic energy as energy the moving arm can still give back when it stops
    observer_horizon = 0.15        # s, CHOSEN (docs/simulation.md): ... and adds the joint damping that would
                                   # dissipate its excess within this time (0.1 before: more damping, more error)
    max_joint_speed = 8.0          # rad/s, ASSUMED: the fastest joint velocity render estimates from q over t; a
                                   # faster one is scaled down to it and said (a sent qd is not; one pose 0.3 rad off
                                   # at 90 Hz: 27 rad/s, which swung the reference posture to a corner)

    # One entry per joint, in the order J1 ... J4 (the same for both arms; the left arm mirrors the right).
    [[joints]]
    name = "shoulder_flexion"          # J1, axis -y: q1 > 0 raises the arm forward
    limits_deg = [0.0, 110.0]          # ASSUMED from the paper's span of 110 deg
    actuation_range_deg = [0.0, 110.0] # paper's gymnastics pretension set-up [qmin, qmax]
    pulley_radius = 0.035              # m, ASSUMED
    muscles_a = 7                      # paper: bundles of seven PAMs
    muscles_b = 7

    [[joints]]
    name = "shoulder_abduction"        # J2, axis -x (right arm): q2 > 0 moves the arm away from the body
    limits_deg = [-10.0, 110.0]        # ASSUMED from the paper's span of 120 deg
    actuation_range_deg = [0.0, 110.0]
    pulley_radius = 0.035
    muscles_a = 7
    muscles_b = 7

    [[joints]]
    name = "elbow_flexion"             # J3, axis -y of the upper arm
    limits_deg = [0.0, 150.0]          # ASSUMED from the paper's span of 150 deg
    actuation_range_deg = [0.0, 90.0]
    pulley_radius = 0.035
    muscles_a = 7
    muscles_b = 7

    [[joints]]
    name = "humeral_rotation"          # J4, fixed in the elbow piece, orthogonal to J3 and the forearm
    limits_deg = [-45.0, 90.0]         # ASSUMED from the paper's span of 135 deg
    actuation_range_deg = [-20.0, 70.0]
    pulley_radius = 0.035
    muscles_a = 7
    muscles_b = 7

    # The wearer's arm (docs/model.md "The wearer's arm"). The default is the empty exo ("none"), so
    # every figure without a wearer stays as it was. A request names a profile below or gives its
    # own wearer ({sex, body_mass, height, support, cuff_upper_arm, cuff_forearm, com_reference}).
    [wearer]
    default = "none"

    # de Leva P. (1996) Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters,
    # J. Biomech. 29(9):1223-1230, table 4. Every value ASSUMED (a population mean, not a measured
    # wearer): mass_fraction of body mass; com_fraction from the proximal joint centre, of the
    # segment's length; gyration = radii of gyration about the sagittal (x), transverse (y) and
    # longitudinal (z) axes, of the segment's length; length [m] for the sample's mean stature
    # reference_height [m] (scaled by height / reference_height). Upper arm: shoulder joint centre
    # -> elbow joint centre; forearm: elbow -> wrist joint centre; hand: wrist -> third metacarpale.
    [wearer.tables.male]
    reference_height = 1.741
    upper_arm = { mass_fraction = 0.0271, com_fraction = 0.5772, gyration = [0.285, 0.269, 0.158], length = 0.2817 }
    forearm = { mass_fraction = 0.0162, com_fraction = 0.4574, gyration = [0.276, 0.265, 0.121], length = 0.2689 }
    hand = { mass_fraction = 0.0061, com_fraction = 0.7900, gyration = [0.628, 0.513, 0.401], length = 0.0862 }

    [wearer.tables.female]
    reference_height = 1.735
    upper_arm = { mass_fraction = 0.0255, com_fraction = 0.5754, gyration = [0.278, 0.260, 0.148], length = 0.2751 }
    forearm = { mass_fraction = 0.0138, com_fraction = 0.4559, gyration = [0.261, 0.257, 0.094], length = 0.2643 }
    hand = { mass_fraction = 0.0056, com_fraction = 0.7474, gyration = [0.531, 0.454, 0.335], length = 0.0780 }

    # Named profiles. Every value ASSUMED. support [0, 1]: the share of the arm's weight the device
    # carries (1: relaxed; 0: the user holds their own arm); cuffs [m] from the joint centre along
    # the upper-arm / forearm link; com_reference "wearer" (centres by the wearer's own segment
    # lengths) or "link" (by the exo's link lengths).
    [wearer.profiles.male_75kg]
    sex = "male"
    body_mass = 75.0
    height = 1.75
    support = 1.0
    cuff_upper_arm = 0.15
    cuff_forearm = 0.20
    com_reference = "wearer"

    [wearer.profiles.female_62kg]
    sex = "female"
    body_mass = 62.0
    height = 1.65
    support = 1.0
    cuff_upper_arm = 0.15
    cuff_forearm = 0.20
    com_reference = "wearer"

    [wearer.profiles.male_75kg_half]
    sex = "male"
    body_mass = 75.0
    height = 1.75
    support = 0.5
    cuff_upper_arm = 0.15
    cuff_forearm = 0.20
    com_reference = "wearer"
