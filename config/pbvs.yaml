# ROS 2 parameter file for every pbvs_ros node (ros2 run pbvs_ros NODE --ros-args --params-file ...).
# Units: SI and radians (REP 103); rotations are rotation vectors [rad].
/**:
  ros__parameters:
    use_sim_time: true
sim:
  ros__parameters:
    robot: cartesian6             # robot model: cartesian6 (urdf/cartesian6.urdf) | panda (pybullet_data franka_panda)
    scenario: paper-exp           # config/scenarios/NAME.yaml or a YAML path: the initial c_M_o
    rate_hz: 25.0                 # camera frame rate [Hz]; one frame = one command period (the paper: 40 ms)
    physics_substeps: 10          # physics substeps per frame [-]; rate_hz * physics_substeps >= 240 Hz
    lockstep: false               # true: wait for the command answering each frame (reproducible); false: free-run at rate_hz
    lockstep_timeout: 1.0         # lockstep: longest wait for a frame's command [s, wall time]
    command_timeout: 0.2          # no command for this long [s, sim time] -> the robot stops
    startup_timeout: 10.0         # before frame 0, wait for an image subscriber (+ a command publisher in lockstep) [s, wall time]; 0 = no wait
    max_frames: 0                 # stop after this many frames [-]; 0 = unlimited
    camera.fx: 800.0              # focal length [px]
    camera.fy: 800.0              # focal length [px]
    camera.cx: 319.5              # principal point [px] (OpenCV: centre of column 0 at u = 0)
    camera.cy: 239.5              # principal point [px]
    camera.width: 640             # image width [px]
    camera.height: 480            # image height [px]
    camera.supersampling: 4       # anti-aliasing: sub-pixels per pixel side [-]
    noise_stddev: 0.0             # Gaussian pixel noise standard deviation [grey levels]
    seed: 0                       # seed of the pixel noise [-]
    # LED centres in the target frame, x y z per LED [m] (regular tetrahedron, side 0.1 m, apex LED 0 on -z)
    target.points: [0.0, 0.0, -0.06123724356957946, 0.0, 0.05773502691896258, 0.020412414523193152, -0.05, -0.028867513459481298, 0.020412414523193152, 0.04999999999999999, -0.028867513459481315, 0.020412414523193152]
    target.led_radii: [0.008, 0.006, 0.004, 0.004]   # LED sphere radii [m]: the symmetry-breaking cue
    target.placement: home        # home: target where the camera at the robot's home sees it at the scenario's initial pose; world_pose: at target.world_pose, IK places the robot
    target.world_pose: [1.2, 0.3, 1.2, -1.2091995761561452, 1.2091995761561452, -1.2091995761561452]   # x y z [m], rotation vector [rad], in world
    hand_eye.use_default: true    # use the robot's default camera mount (cartesian6: the URDF's camera_joint)
    hand_eye.translation: [0.0, 0.0, 0.0]   # camera_optical_frame in the flange link (cartesian6: tool0, panda: panda_hand) [m]
    hand_eye.rotation: [0.0, 0.0, 0.0]      # camera_optical_frame in the flange link, rotation vector [rad]
