# yaml-language-server: $schema=../../schemas/cell.schema.json
# A new workstation (skillcell cell new): edit it, check it (`skillcell cell check`), then
# demonstrate, learn and bench it as the README's "A new workstation" shows.
# Units m, rad, s; poses [x, y, z, qx, qy, qz, qw] in the world frame (robot base at the origin).
format: skillcell-cell
format_version: 1
name: NAME
description: A new workstation - one part to move on a table.

robot:
  model: franka_panda/panda.urdf
  base: [0, 0, 0, 0, 0, 0, 1]
  home: [0.0, -0.5, 0.0, -2.3, 0.0, 1.8, 0.785]
  ee_link: panda_grasptarget  # between the fingertips; z = approach, y = finger axis
  hand_link: panda_hand
  ee_symmetry: 2              # a parallel gripper: the same turned a half-turn
  limits:                     # Franka Panda datasheet
    velocity: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
    acceleration: [15, 7.5, 10, 12.5, 15, 20, 20]
    jerk: [7500, 3750, 5000, 6250, 7500, 10000, 10000]
  gripper_limits: {velocity: 0.15, acceleration: 2.0, jerk: 50.0}   # finger gap

driver: {plugin: pybullet, gui: false, control_rate_hz: 1000, solver_iterations: 20}
bus: {mode: peer, multicast_scouting: false}
teleop: {max_linear: 0.25, max_angular: 1.0, timeout: 0.2}

fixtures:
  - name: table               # its top at z = 0, where the robot base stands
    parts: [{box: [1.4, 1.4, 0.02]}]
    pose: [0.3, 0.0, -0.01, 0, 0, 0, 1]

objects:
  - name: part                # a 3 x 3 x 6 cm block, frame at its centre
    parts: [{box: [0.03, 0.03, 0.06]}]
    mass: 0.1
    stances: {upright: [0, 0, 0, 1]}
    grasps: {top: [0, 0, 0.015, 1, 0, 0, 0]}   # from above, fingers across it
    home: {region: bench, stance: upright, yaw: [0, 0]}

regions:
  bench: {surface: table, x: [0.40, 0.60], y: [-0.15, 0.15]}

problems:   # the benchmark's random problems: the part anywhere on the bench, to another place
  initial: {part: [{region: bench, stance: upright}]}
  goal: {part: [{region: bench, stance: upright}]}

skills:
  - name: Pick
    description: pick the part from the top
    objects: [part]
    demo:                     # the scripted teleoperator's script (tools/demonstrate.py)
      start: {part: {region: bench, stance: upright}}
      steps:
        - {move: {grasp: [part, top], offset: [0, 0, 0.10]}, gripper: open, duration: 1.6}
        - {move: {grasp: [part, top]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {part: {held: true}}

  - name: Place
    description: put the held part down upright at a position on the bench
    objects: [part]
    free: [{name: target, kind: position, region: bench}]
    demo:
      start: {part: {region: bench, stance: upright}}
      after: [Pick]
      steps:
        - {move: {carry: {object: part, position: target, height: 0.04}}, duration: 2.2}
        - {move: {carry: {object: part, position: target, height: 0.004}}, duration: 0.8}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {part: {held: false, stance: upright, position: target}}

  - name: Reset
    description: send the arm home
    objects: []
    demo:
      start: {part: {region: bench, stance: upright}}
      after: [Pick, Place]
      steps:
        - {move: {lift: 0.06}, gripper: open, duration: 0.6}
        - {move: {home: true}, gripper: open, duration: 2.5}
