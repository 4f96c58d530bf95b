# The pipeline across two PCs (format: launch/README.md). On each PC, from this folder's parent:
#   robot PC:   graspstate launch launch/two-pcs.yaml --host robot
#   vision PC:  graspstate launch launch/two-pcs.yaml --host vision
# Each launcher runs a Zenoh router; the vision PC's router connects to the robot PC's, and each
# PC's nodes connect to their own. A client (robot driver, player, camera driver, controller)
# connects to its own PC's router, tcp/127.0.0.1:7447. One that connects to the other PC's
# router (tcp/ROBOT_IP:7447) must run in Zenoh client mode (--mode client): a peer there expects
# direct links to every node (random ports) and gets nothing through a firewall that opens 7447.
# Four EKFs at a live 200 Hz saturate a 2-core robot PC: keep the modes your controller uses
# (graspstate launch ... --disable fusion-rigid ...).
namespace: graspstate
hosts:
  robot:
    listen: [tcp/0.0.0.0:7447]         # every interface: the vision PC connects here
    connect: []
  vision:
    listen: [tcp/127.0.0.1:7447]       # this PC's nodes and local clients (the camera driver)
    connect: [tcp/10.23.0.1:7447]      # edit: the robot PC's address (or --connect tcp/IP:7447)
external: [hand/joint_state, scene/init, camera/image, camera/info]
nodes:
  # --- robot PC: contacts and the EKFs (one per mode; all publish fusion/estimate)
  - id: kinematics
    service: kinematics
    host: robot
    outputs: {query: kinematics/query}
  - id: torque
    service: torque
    host: robot
    outputs: {query: torque/query}
  - id: fusion-rigid
    service: fusion
    host: robot
    params: {estimator: rigid}
    inputs: {joint_state: hand/joint_state, scene: scene/init, kinematics: kinematics/query}
    outputs: {estimate: fusion/estimate, view: fusion/rigid/view}
  - id: fusion-joints
    service: fusion
    host: robot
    params: {estimator: joints}
    inputs: {joint_state: hand/joint_state, scene: scene/init, kinematics: kinematics/query}
    outputs: {estimate: fusion/estimate, view: fusion/joints/view}
  - id: fusion-joints-torque
    service: fusion
    host: robot
    params: {estimator: joints+torque}
    inputs: {joint_state: hand/joint_state, scene: scene/init, kinematics: kinematics/query,
             torque: torque/query}
    outputs: {estimate: fusion/estimate, view: fusion/joints-torque/view}
  - id: fusion-apriltag
    service: fusion
    host: robot
    params: {estimator: joints+torque+apriltag}
    inputs: {joint_state: hand/joint_state, scene: scene/init, camera_info: camera/info,
             features: vision/features, kinematics: kinematics/query, torque: torque/query}
    outputs: {estimate: fusion/estimate, view: fusion/apriltag/view}
  - id: fusion-features
    service: fusion
    host: robot
    enabled: false                     # with vision-extracted (see there)
    params: {estimator: joints+torque+features}
    inputs: {joint_state: hand/joint_state, scene: scene/init, camera_info: camera/info,
             features: vision/features, kinematics: kinematics/query, torque: torque/query}
    outputs: {estimate: fusion/estimate, view: fusion/features/view}
  - id: foxglove
    service: foxglove
    host: robot
    enabled: false                     # --enable foxglove: ws://ROBOT_IP:8765
    params: {host: 0.0.0.0, port: 8765, with_ground_truth: true}

  # --- vision PC: camera features
  - id: vision-apriltag
    service: vision
    host: vision
    params: {sources: apriltag}
    inputs: {image: camera/image, camera_info: camera/info, scene: scene/init}
    outputs: {features: vision/features}
  - id: vision-extracted
    service: vision
    host: vision
    enabled: false                     # on both PCs: --enable vision-extracted --enable fusion-features
    params: {sources: extracted}
    inputs: {image: camera/image, camera_info: camera/info, scene: scene/init,
             view: fusion/features/view}
    outputs: {features: vision/features}
