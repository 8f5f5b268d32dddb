# Torus inspection of the thesis (§4.1, Tables 4.1 and 4.2; SPEC §6).
name: torus13
description: >
  13-joint planar snake coiled on a drum enters a torus through a gap between two
  obstacles and inspects the right half of the annulus, from its bottom (-90 deg) to
  its top (+90 deg) about (-0.9, 0, 3) at mid-radius 1.2 m.
robot:
  urdf: ../models/urdf/snake13_planar.urdf   # hyperik build-urdf --joints 13 ... (see README)
  tip_frame: tip
  # joint 1 unlimited, joints 2-13 +-pi/3 (Table 4.1); the URDF already says so.
start:
  q: [-pi, -pi/3, -pi/3, -pi/3.5, -pi/4.5, -pi/5, -pi/5, -pi/5, -pi/5.5, -pi/5.5,
      -pi/5.5, -pi/5.5, -pi/7.5]
obstacles:
  - {name: drum, kind: repulsive_sphere, center: [0, 0, 0], radius: 0.4,
     critical_distance: 0.05, influence_distance: 0.1, exclude_links: [1, 2, 3]}
  - {name: entrance_left, kind: repulsive_sphere, center: [-1.25, 0, 1.4], radius: 0.15,
     critical_distance: 0.05, influence_distance: 0.1}
  - {name: entrance_right, kind: repulsive_sphere, center: [-0.6, 0, 1.4], radius: 0.15,
     critical_distance: 0.05, influence_distance: 0.1}
  - {name: inner_wall, kind: repulsive_sphere, center: [-0.9, 0, 3], radius: 0.95,
     critical_distance: 0.05, influence_distance: 0.1}
  # The outer wall is a shell with a hole: what is inside stays inside, what is outside
  # stays outside, and only inside the entrance zone (the aperture above the gap) may the
  # body cross it. The zone's rim (x = -1.125 and -0.725 on the wall) sits over the two
  # entrance obstacles.
  - {name: outer_wall, kind: attractive_sphere, center: [-0.9, 0, 3], radius: 1.45,
     critical_distance: 0.05, influence_distance: 0.1,
     entrance_zones: [{center: [-0.925, 0, 1.55], radius: 0.2}]}
task:
  axes: [x, z]
trajectory:
  # Our choice (the thesis gives none): from the start tip straight up through the middle
  # of the entrance gap (x = -0.925), then along the mid-radius circle r = 1.2 about
  # (-0.9, 3) every 15 deg from -90 deg (bottom) to +90 deg (top) through the right side.
  via_points:
    - start
    - [-0.925, 1.30]
    - [-0.910, 1.62]
    - [-0.9, 1.8]                  # -90 deg
    - [-0.589, 1.841]              # -75
    - [-0.300, 1.961]              # -60
    - [-0.051, 2.151]              # -45
    - [0.139, 2.400]               # -30
    - [0.259, 2.689]               # -15
    - [0.300, 3.000]               #   0
    - [0.259, 3.311]               #  15
    - [0.139, 3.600]               #  30
    - [-0.051, 3.849]              #  45
    - [-0.300, 4.039]              #  60
    - [-0.589, 4.159]              #  75
    - [-0.9, 4.2]                  #  90 deg (top)
  duration: 30.0
  hold: 8.0
controller:
  method: exact
  dt: 0.01
  pose_gain: 10.0
  joint_limit_band: 0.1
  joint_limit_gain: 0.3
  max_joint_velocity: 2.0
  obstacle_gain: 3.0
