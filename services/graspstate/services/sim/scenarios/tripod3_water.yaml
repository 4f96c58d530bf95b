# The tripod3 hand (three fingers, nine joints) takes the water bottle standing on the table in
# a power grasp (palm, f1 and f2 on one side, f3 opposite) and lifts it 6 cm.
# Format: graspstate.services.sim.scenario_files. Units in the key names; joint targets in rad.
name: tripod3_water
description: >
  A water bottle standing in front of the palm of the three-fingered tripod3 hand is wrapped by
  its fingers (f1 and f2 from one side, f3 from the other), pulled against the palm and lifted.
hand: tripod3
object: water
palm:                       # palm vertical, its inner face (+z_P) towards +y_W, x_P along x_W
  position_m: [0.0, 0.0, 0.09]
  rpy_deg: [-90.0, 0.0, 0.0]
object_pose:                # the bottle standing on the table, 5 mm off the palm's face
  frame: world
  position_m: [0.0, 0.050, 0.105]
postures:
  open: {f1_prox: -0.25, f2_prox: -0.25, f3_prox: -0.25}
  closed: {f1_prox: 1.2, f1_dist: 1.2, f2_prox: 1.2, f2_dist: 1.2,
           f3_prox: 1.2, f3_mid: 1.2, f3_dist: 1.2}
keyframes:
  - {t_s: 0.0, posture: open}
  - {t_s: 0.5, posture: open}
  - {t_s: 2.0, posture: closed}
  - {t_s: 2.5, posture: closed}
  - {t_s: 4.5, posture: closed, arm_W: [0.0, 0.0, 0.06]}
  - {t_s: 6.0, posture: closed, arm_W: [0.0, 0.0, 0.06]}
camera: {pos_W: [0.15, 0.38, 0.37], target_W: [0.0, 0.05, 0.12]}
held_from_s: 2.5
lift_from_s: 2.5
duration_s: 6.0
torque_scale: 0.5
init_offset:                # the initial estimate 10 mm too far from the palm, 6 mm towards f1/f2
  translation_mm: [6.0, 0.0, 10.0]
  rotation_deg: [0.0, 0.0, 0.0]
