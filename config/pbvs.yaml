# ROS 2 parameter file for every pbvs_ros node (ros2 run pbvs_ros NODE --ros-args --params-file ...).
# Units: SI and radians (REP 103); rotations are rotation vectors [rad].
/**:
  ros__parameters:
    use_sim_time: true
