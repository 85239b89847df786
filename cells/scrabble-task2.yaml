# yaml-language-server: $schema=../schemas/cell.schema.json
# Task-2 of the GTN paper (Sec. VI-A): one letter and a levitation box; re-orientation on the box top only.
# Units m, rad, s; poses [x, y, z, qx, qy, qz, qw] in the world frame (robot base at the origin).
format: skillcell-cell
format_version: 1
name: scrabble-task2
description: One letter to bring to a goal pose in 6D, using a box as a tool to re-orient it on.

robot:
  model: franka_panda/panda.urdf
  base: [0, 0, 0, 0, 0, 0, 1]
  home: [0.0, -0.5, 0.0, -2.3, 0.0, 1.8, 0.785]
  ee_link: panda_grasptarget  # between the fingertips; z = approach, y = finger axis
  hand_link: panda_hand
  ee_symmetry: 2             # a parallel gripper: the same turned a half-turn
  limits:                     # Franka Panda datasheet
    velocity: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
    acceleration: [15, 7.5, 10, 12.5, 15, 20, 20]
    jerk: [7500, 3750, 5000, 6250, 7500, 10000, 10000]
  gripper_limits: {velocity: 0.15, acceleration: 2.0, jerk: 50.0}   # finger gap

driver: {plugin: pybullet, gui: false, control_rate_hz: 1000, solver_iterations: 20}
bus: {mode: peer, multicast_scouting: false}

fixtures:
  - name: table               # what everything stands on; the robot base is at its top, z = 0
    parts: [{box: [1.4, 1.4, 0.02]}]
    pose: [0.3, 0.0, -0.01, 0, 0, 0, 1]
    color: [0.8, 0.8, 0.78, 1]
  - name: platform            # top at z = 0.05
    parts: [{box: [0.36, 0.50, 0.05]}]
    pose: [0.48, 0.05, 0.025, 0, 0, 0, 1]
    color: [0.55, 0.45, 0.35, 1]

objects:
  - name: letter              # an "L", 6 x 2.5 x 8 cm, frame at the centre of its bounding box
    parts:
      - {box: [0.02, 0.025, 0.08], at: [-0.02, 0, 0]}
      - {box: [0.04, 0.025, 0.02], at: [0.01, 0, -0.03]}
    mass: 0.08
    color: [0.85, 0.2, 0.2, 1]
    stances:
      standing: [0, 0, 0, 1]
      lying: [0.7071068, 0, 0, 0.7071068]
    grasps:
      top: [-0.02, 0, 0.025, 0, 1, 0, 0]                  # standing: from above, across the thickness
      side: [0.02, 0, -0.03, 0, -0.7071068, 0, 0.7071068]  # standing: the foot's end, horizontally
      flat: [-0.02, 0, 0.02, 0.5, 0.5, -0.5, 0.5]          # lying: from above, across the stem
    home: {region: letter_home, stance: standing, yaw: [0, 0]}

  - name: box                 # the levitation box, 6 x 6 x 10 cm, frame at its centre
    parts: [{box: [0.06, 0.06, 0.10]}]
    mass: 0.3
    color: [0.2, 0.4, 0.85, 1]
    stances: {upright: [0, 0, 0, 1]}
    grasps:
      top: [0, 0, 0.035, 0, 1, 0, 0]
    home: {region: box_home, stance: upright, yaw: [0, 0]}

regions:
  platform: {surface: platform, x: [0.36, 0.60], y: [0.08, 0.26]}         # letters, clear of the box
  letter_home: {surface: platform, x: [0.50, 0.50], y: [0.17, 0.17]}
  workspace: {surface: platform, x: [0.36, 0.60], y: [0.06, 0.26]}
  box_home: {surface: platform, x: [0.45, 0.45], y: [-0.115, -0.115]}
  box_area: {surface: platform, x: [0.40, 0.50], y: [-0.14, -0.09]}
  box_edge: {surface: box, x: [-0.003, 0.003], y: [-0.027, -0.023]}       # standing, foot over the box's -y side
  box_middle: {surface: box, x: [-0.003, 0.003], y: [-0.003, 0.003]}      # lying on the box
  box_top: {surface: box, x: [-0.03, 0.03], y: [-0.03, 0.03]}

problems:   # the benchmark's random problems: the letter anywhere on the platform, standing or lying
  initial: {letter: [{region: platform, stance: standing}, {region: platform, stance: lying}]}
  goal: {letter: [{region: platform, stance: standing}, {region: platform, stance: lying}]}

skills:
  - name: Pi_St
    description: pick a standing letter from the top
    objects: [letter]
    demo:
      count: 24   # more starts than a frame has state dimensions (15): fewer overfit it
      start: {letter: {region: [platform, box_middle], stance: standing}}
      steps:
        - {move: {grasp: [letter, top], offset: [0, 0, 0.10]}, gripper: open, duration: 1.6}
        - {move: {grasp: [letter, top]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {letter: {held: true}}

  - name: Pi_Si
    description: pick a standing letter from the side; only where its foot overhangs the box
    objects: [letter, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter: {region: box_edge, stance: standing, yaw: [-1.65, -1.49]}}
      steps:
        - {move: {grasp: [letter, side], back: 0.07, offset: [0, 0, 0.10]}, gripper: open, duration: 1.8}
        - {move: {grasp: [letter, side], back: 0.07}, duration: 0.8}
        - {move: {grasp: [letter, side]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.03}, duration: 0.6}
      expect: {letter: {held: true}}

  - name: Pi_Fl
    description: pick a lying letter from the top
    objects: [letter]
    demo:
      count: 24
      start: {letter: {region: [platform, box_middle], stance: lying}}
      steps:
        - {move: {grasp: [letter, flat], offset: [0, 0, 0.10]}, gripper: open, duration: 1.6}
        - {move: {grasp: [letter, flat]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {letter: {held: true}}

  - name: Re_St2Fl
    description: lay a side-grasped standing letter down on the box
    objects: [letter, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter: {region: box_edge, stance: standing, yaw: [-1.65, -1.49]}}
      after: [Pi_Si]
      steps:
        - {move: {carry: {object: letter, stance: lying, height: 0.05}}, duration: 1.6}
        - {move: {carry: {object: letter, stance: lying, height: 0.004}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.08}, duration: 1.0}
      expect: {letter: {held: false, stance: lying, region: box_top}}

  - name: Re_Fl2St
    description: stand a top-grasped lying letter up on the box
    objects: [letter, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter: {region: box_middle, stance: lying, yaw: [3.06, 3.22]}}
      after: [Pi_Fl]
      steps:
        - {move: {carry: {object: letter, stance: standing, height: 0.03}}, duration: 1.6}
        - {move: {carry: {object: letter, stance: standing, height: 0.004}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.08}, duration: 1.0}
        - {move: {lift: 0.12}, duration: 0.8}   # the hand spans 10 cm across its fingers: clear of the letter
      expect: {letter: {held: false, stance: standing, region: box_top}}

  - name: Ro_St
    description: turn a held standing letter to a yaw
    objects: [letter]
    free: [{name: yaw, kind: yaw, range: [-3.14159, 3.14159]}]
    demo:
      count: 24
      start: {letter: {region: [platform, box_middle], stance: standing}}   # where the pick finds it
      after: [Pi_St]
      steps:
        - {move: {carry: {object: letter, yaw: yaw, height: 0.12}}, duration: 2.5}
      expect: {letter: {held: true, yaw: yaw}}

  - name: Ro_Fl
    description: turn a held lying letter to a yaw
    objects: [letter]
    free: [{name: yaw, kind: yaw, range: [-3.14159, 3.14159]}]
    demo:
      count: 24
      start: {letter: {region: [platform, box_middle], stance: lying}}   # where the pick finds it
      after: [Pi_Fl]
      steps:
        - {move: {carry: {object: letter, yaw: yaw, height: 0.12}}, duration: 2.5}
      expect: {letter: {held: true, yaw: yaw}}

  - name: Tr_St
    description: put a held standing letter down at a position
    objects: [letter]
    free: [{name: target, kind: position, region: [workspace, box_edge, box_middle]}]
    demo:
      count: 24
      start: {letter: {region: [platform, box_middle], stance: standing}}   # where the pick finds it
      after: [Pi_St]
      steps:
        - {move: {carry: {object: letter, position: target, height: 0.04}}, duration: 2.2}
        - {move: {carry: {object: letter, position: target, height: 0.004}}, duration: 0.8}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {letter: {held: false, stance: standing, position: target}}

  - name: Tr_Fl
    description: put a held lying letter down at a position (not over the box's edge, where it falls off)
    objects: [letter]
    free: [{name: target, kind: position, region: [workspace, box_middle]}]
    demo:
      count: 24
      start: {letter: {region: [platform, box_middle], stance: lying}}   # where the pick finds it
      after: [Pi_Fl]
      steps:
        - {move: {carry: {object: letter, position: target, height: 0.04}}, duration: 2.2}
        - {move: {carry: {object: letter, position: target, height: 0.004}}, duration: 0.8}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {letter: {held: false, stance: lying, position: target}}

  - name: Reset
    description: send the arm home
    objects: []
    demo:
      count: 60
      setups: preceding   # from wherever each skill that can precede it leaves the arm
      steps:   # up first: beside a letter just stood up on the box, going home straight sweeps it off
        - {move: {lift: 0.10}, gripper: open, duration: 0.8}
        - {move: {home: true}, gripper: open, duration: 2.5}

  - name: Pi_Bx
    description: pick the box from the top
    objects: [box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright}}
      steps:
        - {move: {grasp: [box, top], offset: [0, 0, 0.10]}, gripper: open, duration: 1.6}
        - {move: {grasp: [box, top]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.10}, duration: 1.0}
      expect: {box: {held: true}}

  - name: Tr_Bx
    description: put the held box down at a position
    objects: [box]
    free: [{name: target, kind: position, region: box_area}]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright}}
      after: [Pi_Bx]
      steps:
        - {move: {carry: {object: box, position: target, height: 0.03}}, duration: 2.0}
        - {move: {carry: {object: box, position: target, height: 0.003}}, duration: 0.8}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {box: {held: false, stance: upright, position: target}}
