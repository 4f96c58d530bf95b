# The whole pipeline on one PC (graspstate launch launch/demo.yaml; format: launch/README.md).
# Clients (a player, a recorder, your controller) connect to tcp/127.0.0.1:7447, e.g.
#   graspstate service player recordings/ketchup.mcap --connect tcp/127.0.0.1:7447 \
#       --wait-for fusion-joints-torque
namespace: graspstate
# config: ../graspstate.yaml       # a project config file (graspstate config --dump) for every node
hosts:
  local:
    listen: [tcp/127.0.0.1:7447]
    connect: []
# Produced outside the graph: the hand's driver, the camera driver, or a player / the sim node.
external: [hand/joint_state, scene/init, camera/image, camera/info]
nodes:
  # --- contacts: queryables fusion asks once per step
  - id: kinematics
    service: kinematics
    outputs: {query: kinematics/query}
  - id: torque
    service: torque
    outputs: {query: torque/query}

  # --- one EKF per estimator mode (the paper's columns, and the rigid baseline). All publish on
  # fusion/estimate (GraspEstimate.mode tells them apart); each answers view queries on its own key.
  - id: fusion-rigid
    service: fusion
    params: {estimator: rigid}
    inputs: {joint_state: hand/joint_state, scene: scene/init, kinematics: kinematics/query}
    outputs: {estimate: fusion/estimate, view: fusion/rigid/view}
  - id: fusion-joints
    service: fusion
    params: {estimator: joints}
    inputs: {joint_state: hand/joint_state, scene: scene/init, kinematics: kinematics/query}
    outputs: {estimate: fusion/estimate, view: fusion/joints/view}
  - id: fusion-joints-torque
    service: fusion
    params: {estimator: joints+torque}
    inputs: {joint_state: hand/joint_state, scene: scene/init, kinematics: kinematics/query,
             torque: torque/query}
    outputs: {estimate: fusion/estimate, view: fusion/joints-torque/view}
  - id: fusion-apriltag
    service: fusion
    params: {estimator: joints+torque+apriltag}
    inputs: {joint_state: hand/joint_state, scene: scene/init, camera_info: camera/info,
             features: vision/features, kinematics: kinematics/query, torque: torque/query}
    outputs: {estimate: fusion/estimate, view: fusion/apriltag/view}

  # --- camera features
  - id: vision-apriltag
    service: vision
    params: {sources: apriltag}
    inputs: {image: camera/image, camera_info: camera/info, scene: scene/init}
    outputs: {features: vision/features}

  # --- off by default (graspstate launch launch/demo.yaml --enable ID)
  # Extracted contour features (about 100 ms an image): vision renders the virtual view of
  # fusion-features' estimate. Every vision node publishes on vision/features; a fusion node
  # fuses the sources of its mode (FeatureSet.source) and counts the others as rejected.
  - id: vision-extracted
    service: vision
    enabled: false
    params: {sources: extracted}
    inputs: {image: camera/image, camera_info: camera/info, scene: scene/init,
             view: fusion/features/view}
    outputs: {features: vision/features}
  - id: fusion-features
    service: fusion
    enabled: false
    params: {estimator: joints+torque+features}
    inputs: {joint_state: hand/joint_state, scene: scene/init, camera_info: camera/info,
             features: vision/features, kinematics: kinematics/query,
             torque: torque/query}
    outputs: {estimate: fusion/estimate, view: fusion/features/view}
  # The pipeline in Foxglove: ws://127.0.0.1:8765. The switch: graspstate launch ...
  # --disable foxglove; `graspstate demo` leaves it off unless given --foxglove.
  - id: foxglove
    service: foxglove
    params: {port: 8765, with_ground_truth: true}
  # A live simulated run instead of a driver (--enable sim): the external keys, in real time.
  - id: sim
    service: sim
    enabled: false
    restart: on-failure
    args: [ketchup]
    params: {loop: true}
    outputs: {scene_init: scene/init, joint_state: hand/joint_state, camera_info: camera/info,
              image: camera/image}
