# ROS 2 parameter file for every pbvs_ros node (ros2 run pbvs_ros NODE --ros-args --params-file ...).
# Written by `make params-file` (pbvs param defaults) from each node's declared parameters: edit
# those (PARAMS in pbvs_ros/nodes/NODE.py), not this file; test_params.py fails when the two differ.
# Units: SI and radians (REP 103); rotations are rotation vectors [rad]. Each value is the node's
# default; the comment is its descriptor's description (`ros2 param describe`), with its range.
# Sections are keyed /**/NODE: they apply to the node under any namespace (-r __ns:=/robot1).
/**:
  ros__parameters:
    use_sim_time: true            # node clock from /clock, which the sim publishes (rclpy's default: false)

/**/sim:
  ros__parameters:
    # Read-only, applied when the node starts: every parameter but lockstep_timeout, command_timeout.
    physics_substeps: 10          # physics substeps per frame [-]; rate_hz * physics_substeps >= 240 Hz; range [1, 2400]
    lockstep_timeout: 1.0         # lockstep: longest wait for a frame's command [s, wall time] (frame 0's: up to startup_timeout if longer); range [0, 3600]
    command_timeout: 0.2          # no command for this long [s, sim time] -> the robot stops; range [0.001, 3600]
    startup_timeout: 10.0         # before frame 0, wait this long [s, wall time] for an image subscriber (and, in lockstep, a command publisher, then for frame 0's command); 0 = no wait; range [0, 3600]
    max_frames: 0                 # stop after this many frames [frames]; 0 = unlimited; range [0, 2147483647]
    camera.fx: 800.0              # focal length fx [px]; range [1, 100000]
    camera.fy: 800.0              # focal length fy [px]; range [1, 100000]
    camera.cx: 319.5              # principal point cx [px] (centre of column 0 at u = 0); range [-100000, 100000]
    camera.cy: 239.5              # principal point cy [px] (centre of row 0 at v = 0); range [-100000, 100000]
    camera.width: 640             # image width [px]; range [1, 10000]
    camera.height: 480            # image height [px]; range [1, 10000]
    camera.supersampling: 4       # anti-aliasing: sub-pixels per pixel side [-]; range [1, 16]
    noise_stddev: 0.0             # Gaussian pixel noise standard deviation [grey levels]; range [0, 255]
    seed: 0                       # seed of the pixel noise, the distractors and the LED jitter (streams of their own) [-]; range [0, 2147483647]
    target.points: [0.0, 0.0, -0.06123724356957946, 3.53525079574969e-18, 0.05773502691896258, 0.020412414523193152, -0.05, -0.028867513459481298, 0.020412414523193152, 0.04999999999999999, -0.028867513459481315, 0.020412414523193152] # LED centres in the target frame, x y z per LED [m]
    target.led_radii: [0.008, 0.006, 0.004, 0.004] # LED sphere radii [m], one per point
    target.placement: home        # home: target where the camera at the robot's home sees it at the scenario's initial pose; world_pose: at target.world_pose (IK places the robot) (one of: home, world_pose)
    target.world_pose: [1.2, 0.3, 1.2, -1.2091995761561452, 1.2091995761561452, -1.2091995761561452] # target pose in the world: x y z [m], rotation vector [rad] (target.placement world_pose)
    hand_eye.use_default: true    # use the robot's default camera mount (ignore hand_eye.translation/rotation)
    hand_eye.translation: [0.0, 0.0, 0.0] # camera_optical_frame in the flange link [m]
    hand_eye.rotation: [0.0, 0.0, 0.0] # camera_optical_frame in the flange link, rotation vector [rad]
    robot_dynamics: kinematic     # kinematic: a perfect robot, every command executed exactly; dynamic: PyBullet velocity motors with the URDF's efforts, masses and inertias under gravity, so the joints follow the command with lag and saturation and /joint_states reports what they did (one of: kinematic, dynamic)
    max_acceleration: [0.0]       # limit on the change of the commanded joint velocity [rad/s^2 or m/s^2]: one value per joint in /joint_states order, or one for every joint; 0 = unlimited
    command_delay_frames: 0       # look-and-move delay d [frames]: the command answering frame k is applied from frame k + d on; the robot stops command_timeout after a command came into force; range [0, 100]
    target.motion: none           # the target's motion in the world frame from its initial pose (translation only; circle: docs/design.md) (one of: none, linear, circle, sinusoid)
    target.speed: 0.0             # target speed, linear and circle [m/s]; range [0, 100]
    target.direction: [1.0, 0.0, 0.0] # direction of the motion, world frame, normalised (circle: the normal of its plane); not zero [-]
    target.radius: 0.1            # circle radius [m] (within ]0, 100]: 0 refused)
    target.amplitude: 0.0         # sinusoid amplitude [m]; range [0, 100]
    target.frequency: 0.0         # sinusoid frequency [Hz]; range [0, 1000]
    camera_info_error.focal: 0.0  # published fx, fy = true * (1 + focal); the image uses the true ones [-]; range [-0.5, 0.5]
    camera_info_error.principal_point: [0.0, 0.0] # added to the published cx, cy: du dv [px]
    hand_eye_error.translation: [0.0, 0.0, 0.0] # true camera mount = hand_eye @ pose(error): translation [m]
    hand_eye_error.rotation: [0.0, 0.0, 0.0] # true camera mount = hand_eye @ pose(error): rotation vector [rad]
    distractors: 0                # bright spots (reflections) in the image [-]; range [0, 1024]
    distractor_motion: static     # static: drawn once; random: drawn anew every frame; moving: drifting, wrapping around (one of: static, random, moving)
    distractor_speed: 1.0         # drift of a moving distractor [px/frame]; range [0, 10000]
    distractor_radius: 3.0        # radius of a distractor spot [px] (within ]0, 1000]: 0 refused)
    point_noise_px: 0.0           # each LED image moved by a Gaussian of this standard deviation per coordinate, every frame [px]; range [0, 100]
    # Chosen per run (by `pbvs launch`, or by you with -p, which a section here would outrank),
    # so listed as comments, defaults shown:
    # robot: cartesian6           # robot model (one of: cartesian6, panda)
    # scenario: paper-exp         # scenario name (config/scenarios) or YAML path: the initial c_M_o
    # rate_hz: 25.0               # camera frame rate [Hz]; one frame = one command period; range [0.1, 1000]
    # lockstep: false             # true: wait for the command answering each frame; false: free-run at rate_hz
    # startup_readers: ['']       # before frame 0, also wait for these readers: TOPIC@NODE (a subscription of node NODE), TOPIC (one subscriber) or TOPIC=N (N subscribers), relative names in the sim's namespace, e.g. sim/target_pose_true@pbvs_launch_monitor

/**/led_detector:
  ros__parameters:
    # Read-only, applied when the node starts: image_qos.
    threshold: 0                  # fixed threshold [grey level, 0-255]; 0 = automatic; range [0, 255]
    auto_fraction: 0.5            # automatic threshold: background + fraction * (peak - background) [-]; range [0.01, 0.99]
    min_contrast: 40              # peak - background below this: no LED in the frame [grey levels]; range [0, 255]
    min_area: 3                   # smallest blob [px above threshold]; smaller is noise; range [1, 1000000]
    max_area: 5000                # largest blob [px above threshold]; larger is not an LED; range [1, 100000000]
    max_blobs: 8                  # keep at most this many blobs, the largest [-]; range [1, 1000]
    margin: 2                     # ring around a blob included in its barycenter [px]; range [0, 20]
    max_elongation: 1.5           # blob elongation above which it is flagged merged [-]; range [1, 100]
    publish_flagged: false        # also publish blobs touching the border or merged (biased barycenters)
    max_pixels: 16777216          # larger images (width * height) are refused unread: one would hold the node for seconds and gigabytes [px]; range [1, 4611686018427387904]
    # Chosen per run (by `pbvs launch`, or by you with -p, which a section here would outrank),
    # so listed as comments, defaults shown:
    # image_qos: sensor_data      # image subscription: sensor_data (best effort, any camera) or reliable (no frame lost; needs a reliable publisher); read at start (one of: sensor_data, reliable)

/**/pose_estimator:
  ros__parameters:
    method: posit                 # pose method: POSIT (the paper's), POSIT + Levenberg-Marquardt, or OpenCV SQPnP (one of: posit, posit_lm, sqpnp)
    target.points: [0.0, 0.0, -0.06123724356957946, 3.53525079574969e-18, 0.05773502691896258, 0.020412414523193152, -0.05, -0.028867513459481298, 0.020412414523193152, 0.04999999999999999, -0.028867513459481315, 0.020412414523193152] # LED centres in the target frame, x y z per LED [m]
    target.led_radii: [0.008, 0.006, 0.004, 0.004] # LED sphere radii [m], the labelling's size cue
    posit.tolerance: 1.0e-08      # POSIT stops when no eps_i changes by more than this [-]; range [1e-15, 0.01]
    posit.max_iterations: 100     # POSIT iteration limit [-]; range [1, 10000]
    labelling.max_reprojection_px: 2.0 # largest reprojection RMS of a published pose [px]; range [0.001, 1000]
    labelling.pixel_sigma_px: 0.1 # assumed blob-centre noise per coordinate [px]; range [0.0001, 100]
    labelling.size_sigma: 0.02    # assumed relative blob-area noise [-, log units]; range [0.0001, 10]
    labelling.rim_px: 0.05        # pixelisation: relative area noise += rim_px / blob radius [px]; range [0, 10]
    labelling.max_size_chi2: 16.0 # size-cue chi-square above which labels are refused [-]; range [0.001, 1e+06]
    labelling.min_evidence: 16.0  # acquisition: chi-square lead of the best labelling over the next [-]; range [0, 1e+06]
    labelling.gate_px: 20.0       # tracking: largest distance of a blob from its predicted LED [px]; range [0.001, 10000]
    labelling.ambiguity_ratio: 2.0 # tracking: second-nearest blob at least this many times farther [-]; range [1, 1000]
    labelling.max_lost_frames: 5  # frames without a pose before the track is dropped [-]; range [0, 100000]
    labelling.max_acquire_blobs: 5 # acquisition: most blobs whose assignments to the LEDs are tried (4: 24 fits, 5: 120, 6: 360; their times: docs/benchmarks.md) [-]; range [1, 10]
    log_period: 1.0               # at most one 'no pose' log line per this period [s]; range [0, 3600]

/**/controller:
  ros__parameters:
    task_function.gain: 1.5       # task-function gain lambda [1/s]: e decays as exp(-lambda t); range [1e-06, 100]
    task_function.gain_schedule: constant # constant: task_function.gain throughout (the paper's); adaptive: ViSP's adaptive gain lambda(|e|_inf) = a exp(-b |e|_inf) + c from task_function.adaptive.* (one of: constant, adaptive)
    task_function.adaptive.gain_at_zero: 15.0 # adaptive: lambda(0), the gain at zero error [1/s]; at least gain_at_infinity; range [1e-06, 100]
    task_function.adaptive.gain_at_infinity: 1.5 # adaptive: lambda(inf), the gain's limit for a large error [1/s]; at most gain_at_zero; range [1e-06, 100]
    task_function.adaptive.slope_at_zero: 30.0 # adaptive: -lambda'(0), the gain's decrease per unit of |e|_inf at zero error [1/s per m or rad] (ViSP's slope_at_zero); range [0, 10000]
    task_function.interaction: desired # signal the interaction matrix L is taken at (one of: desired, current)
    task_function.interaction_model: paper # paper: eq. 12-13 (orientation block -I); exact: with the SO(3) Jacobian (one of: paper, exact)
    screw.lambda: 0.5             # fraction of the screw motion commanded per sample [-] (eq. 24: 0 stands still, 2 oscillates; ]0, 1[ decreases monotonically) (within ]0, 2[: 0 and 2 refused)
    hand_eye.use_default: true    # use the robot's default camera mount (ignore hand_eye.translation/rotation)
    hand_eye.translation: [0.0, 0.0, 0.0] # camera_optical_frame in the flange link [m]
    hand_eye.rotation: [0.0, 0.0, 0.0] # camera_optical_frame in the flange link, rotation vector [rad]
    lower_singularity_threshold: 100.0 # joint_velocity: above this condition number of the camera Jacobian, motion that raises it slows down linearly (MoveIt Servo's parameter) [-]; below hard_stop_singularity_threshold (within [1, 1e+12[: 1e+12 refused)
    hard_stop_singularity_threshold: 200.0 # joint_velocity: at this condition number, motion that raises it stops [-]; above lower_singularity_threshold (within ]1, 1e+12]: 1 refused)
    max_linear_speed: 1.0         # camera linear speed limit [m/s]; range [1e-06, 100]
    max_angular_speed: 1.99       # camera angular speed limit [rad/s] (1.99 = 114 deg/s); range [1e-06, 100]
    pose_timeout: 0.2             # no pose for this long [s] -> zero command; the followed pose publisher silent this long -> the next one heard is followed; range [0.001, 60]
    pose_max_age: 0.1             # a pose stamped more than this [s] before or after the node clock (sim time with use_sim_time) is refused: zero command; range [1e-06, 3600]
    converged.translation: 0.001  # converged when |X - X*| is below this [m]; range [0, 10]
    converged.rotation: 0.003490658503988659 # converged when the rotation error is below this [rad] (0.2 deg); range [0, 3.2]
    watchdog_rate: 25.0           # rate of the pose-timeout check and of the zero commands of both timeouts [Hz]; a change restarts the check's timer; range [0.1, 1000]
    command_delay_frames: 0       # the plant's delay the controller is told of, as the sim's parameter of that name: the command answering frame k moves the robot from frame k + d [frames]; a lambda (screw.lambda, or task_function.gain * sample_period) at or beyond 2 sin(pi / (2 (2d + 1))) is taken with a warning; range [0, 100]
    max_linear_acceleration: 0.0  # limit of the change of V between commands [m/s^2], along the line to the law's twist; 0: none (within 0 or [0.001, 1000])
    max_angular_acceleration: 0.0 # limit of the change of Omega between commands [rad/s^2], with the same common factor as the linear one; 0: none (within 0 or [0.001, 1000])
    enabled: true                 # false: zero commands answering every pose while the poses are still checked, the status published and learn_reference served (the robot taught by other means)
    pose_filter: none             # filter of the measured pose before the law: none, or kalman (constant-velocity EKF on SE(3) fed with the commanded twist, with an innovation gate); a change resets the filter (one of: none, kalman)
    pose_filter.process_noise.linear: 0.5 # kalman: white acceleration of the target's twist, linear part [m/s^2] (it must also cover the camera's error in executing the commanded twist); range [0, 100]
    pose_filter.process_noise.angular: 1.0 # kalman: white acceleration of the target's twist, angular part [rad/s^2]; range [0, 100]
    pose_filter.measurement_noise.translation: 0.002 # kalman: standard deviation of the measured position [m]; range [1e-09, 10]
    pose_filter.measurement_noise.rotation: 0.01 # kalman: standard deviation of the measured orientation [rad]; range [1e-09, 3.2]
    pose_filter.gate: 5.0         # kalman: a pose farther than this from the prediction [sigmas: Mahalanobis distance of the 6-dof innovation] is an outlier, not fused: the law runs on the prediction; range [0.5, 1e+06]
    pose_filter.max_rejections: 5 # kalman: after this many consecutive outliers [poses] the next pose beyond the gate re-initialises the filter, as it does pose_timeout after the last pose fused (a real jump is not refused forever); range [0, 1000000]
    feedforward: false            # with pose_filter kalman only: add the twist Ad(c_M_o) xi that follows the target's estimated motion to the law's, before the speed limits (tracking without the lag v / lambda)
    # Chosen per run (by `pbvs launch`, or by you with -p, which a section here would outrank),
    # so listed as comments, defaults shown:
    # law: task_function          # control law: the paper's first (task_function) or second (screw) approach (one of: task_function, screw)
    # sample_period: 0.04         # sampling period dt [s]: the screw twist is log(C)/dt; range [0.0001, 10]
    # output: twist               # twist: /cmd_twist; joint_velocity: /joint_velocity_controller/commands (one of: twist, joint_velocity)
    # robot: cartesian6           # robot kinematic model for the camera Jacobian (joint_velocity output)
    # desired.translation: [0.0, 0.0, 0.75] # desired target position in the camera frame, c*_t_o [m]
    # desired.rotation: [0.2617993877991494, 0.0, 0.0] # desired target orientation in the camera frame, rotation vector [rad]
    # clock_timeout: 0.0          # the node clock (sim time) still for this long of wall time [s] while a nonzero command is in force -> zero commands (within it, at most 20 ms early): the link to the clock's host is down (`pbvs launch --realtime` sets pose_timeout); 0: off, as lockstep needs (the clock waits for each command there) (within 0 or [0.05, 60])

/**/recorder:
  ros__parameters:
    # Every parameter is read-only: it is applied when the node starts.
    include_hidden_topics: false  # with all_topics or regex, also record hidden topics (a name part starting with _)
    chunk_size: 1048576           # MCAP chunk size [bytes]; a SIGKILL loses at most the chunk being built; range [1, 2147483648]
    max_chunk_interval: 1.0       # close the chunk being built at least this often [s, wall]: what a SIGKILL can lose; range [0.01, 3600]
    qos_depth: 100                # history depth of the recording subscriptions [messages]; range [1, 100000]
    discovery_period: 0.1         # period of the graph polling for new topics and publishers [s]; range [0.01, 60]
    # Chosen per run (by `pbvs launch`, or by you with -p, which a section here would outrank),
    # so listed as comments, defaults shown:
    # output: ''                  # bag directory to create; empty: bags/rosbag2_<YYYY_MM_DD-HH_MM_SS>
    # topics: []                  # topics to record (full names); empty: see all_topics and regex
    # all_topics: false           # record every topic (hidden ones only with include_hidden_topics)
    # regex: ''                   # also record the topics whose full name matches this regular expression
    # exclude_regex: ''           # do not record the topics whose full name matches this regular expression
    # compression: none           # MCAP chunk compression (one of: none, zstd)
    # max_bag_size: 0             # start the next .mcap file beyond this size [bytes]; 0: never split by size (within 0 or [1024, 4611686018427387904])
    # max_bag_duration: 0.0       # start the next .mcap file beyond this span of log time [s]; 0: never; range [0, 1e+09]
    # overwrite: false            # replace an existing bag at output instead of refusing

/**/player:
  ros__parameters:
    # Every parameter is read-only: it is applied when the node starts.
    qos_depth: 10                 # history depth of the playback publishers [messages]; range [1, 100000]
    wait_for_subscribers_timeout: 10.0 # give up waiting for subscribers after this long [s]; range [0, 3600]
    exit_on_end: true             # exit when the bag has been played (no effect with loop)
    # Chosen per run (by `pbvs launch`, or by you with -p, which a section here would outrank),
    # so listed as comments, defaults shown:
    # bag: ''                     # bag directory or .mcap file to play
    # topics: []                  # topics to play (recorded names); empty: all
    # rate: 1.0                   # playback speed factor (2: twice as fast) [-]; range [0.001, 1000]
    # loop: false                 # play the bag again and again
    # start_offset: 0.0           # skip this much of the bag's beginning [s]; range [0, 1e+09]
    # delay: 0.0                  # wait this long after creating the publishers before playing [s]; range [0, 3600]
    # clock: 0.0                  # publish /clock at this rate [Hz] from the bag time; 0: do not; range [0, 10000]
    # qos_reliability: ''         # override every topic's reliability; empty: as recorded (one of: '', reliable, best_effort)
    # qos_durability: ''          # override every topic's durability; empty: as recorded (one of: '', volatile, transient_local)
    # wait_for_subscribers: 0     # before playing, wait until every publisher has this many subscribers [-]; range [0, 1000]
    # start_paused: false         # start paused (resume with the ~/resume service)
    # skip_damaged: false         # play the intact chunks of a damaged or truncated bag instead of refusing it
