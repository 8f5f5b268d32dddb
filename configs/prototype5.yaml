# The IIT prototype of the thesis (chapter 5; SPEC §6).
name: prototype5
description: >
  5-joint planar snake (links 0.5 m, base fixed) reaches along a spline through five via
  points, past an obstacle on its right and under a ceiling.
robot:
  urdf: ../models/urdf/snake5_planar.urdf
  tip_frame: tip
  # limits +-(0.9, 1.3, 0.95, 1.1, 1.3) rad, in the URDF
start:
  q: [0.790, 0.786, 0.787, 0.786, 0.788]
obstacles:
  - {name: obstacle, kind: repulsive_sphere, center: [0.75, 0, 0.4], radius: 0.225,
     critical_distance: 0.05, influence_distance: 0.1}
  # The thesis does not give the ceiling's height. Ours: z = 2.3 m, 0.3 m above the
  # highest via point (z = 2.0), so that the tip can reach every via point with the
  # body clear of the ceiling's influence distance.
  - {name: ceiling, kind: half_space, center: [0, 0, 2.3], normal: [0, 0, -1],
     critical_distance: 0.05, influence_distance: 0.1}
task:
  axes: [x, z]
trajectory:
  via_points: [start, [1.25, 1.2], [0.3, 2.0], [2.1, 1.1], [1.5, 0.1], [1.0, 0.1]]
  duration: 60.0
  hold: 20.0
controller:
  method: exact
  dt: 0.01
  pose_gain: 10.0
  joint_limit_band: 0.1
  joint_limit_gain: 0.3
  max_joint_velocity: 2.0
  obstacle_gain: 3.0
  # A partly active obstacle row takes only its share of its direction from the tip
  # (ControllerSettings.activation_projector). With the default, full projector, link 2
  # is held at d_i from the obstacle from t = 10 s on, joints 3-5 reach their limits and
  # exact stays 1.5 m from the path to the end (README, Results).
  activation_projector: weighted
