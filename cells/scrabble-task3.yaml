# yaml-language-server: $schema=../schemas/cell.schema.json
# Task-3 of the GTN paper (Sec. VI-A): three letters and a levitation box; goals include stacks.
# Units m, rad, s; poses [x, y, z, qx, qy, qz, qw] in the world frame (robot base at the origin).
format: skillcell-cell
format_version: 1
name: scrabble-task3
description: Three letters to bring to a goal formation in 6D (stacks included), re-oriented on a box.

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
  - name: letter_L            # an "L", 6 x 2.5 x 8 cm, frame at the centre of its bounding box
    parts:
      - {box: [0.02, 0.025, 0.08], at: [-0.02, 0, 0]}
      - {box: [0.04, 0.025, 0.02], at: [0.01, 0, -0.03]}
    mass: 0.08
    color: [0.85, 0.2, 0.2, 1]
    stances:
      standing: [0, 0, 0, 1]
      lying: [0.7071068, 0, 0, 0.7071068]
    grasps:
      top: [-0.02, 0, 0.025, 0, 1, 0, 0]
      side: [0.02, 0, -0.03, 0, -0.7071068, 0, 0.7071068]
      flat: [-0.02, 0, 0.02, 0.5, 0.5, -0.5, 0.5]
    home: {region: home_L, stance: lying, yaw: [0, 0]}
  - name: letter_C            # a "C", 6 x 2.5 x 8 cm, frame at the centre of its bounding box
    parts:
      - {box: [0.015, 0.025, 0.08], at: [-0.0225, 0, 0]}
      - {box: [0.045, 0.025, 0.015], at: [0.0075, 0, 0.0325]}
      - {box: [0.045, 0.025, 0.015], at: [0.0075, 0, -0.0325]}
    mass: 0.08
    color: [0.2, 0.7, 0.3, 1]
    stances:
      standing: [0, 0, 0, 1]
      lying: [0.7071068, 0, 0, 0.7071068]
    grasps:
      top: [-0.0225, 0, 0.025, 0, 1, 0, 0]
      side: [0.02, 0, -0.0325, 0, -0.7071068, 0, 0.7071068]
      flat: [-0.0225, 0, 0.0, 0.5, 0.5, -0.5, 0.5]
    home: {region: home_C, stance: lying, yaw: [0, 0]}
  - name: letter_J            # a "J", 6 x 2.5 x 8 cm, frame at the centre of its bounding box
    parts:
      - {box: [0.02, 0.025, 0.08], at: [0.02, 0, 0]}
      - {box: [0.04, 0.025, 0.02], at: [-0.01, 0, -0.03]}
      - {box: [0.015, 0.025, 0.02], at: [-0.0225, 0, -0.01]}
    mass: 0.08
    color: [0.9, 0.7, 0.1, 1]
    stances:
      standing: [0, 0, 0, 1]
      lying: [0.7071068, 0, 0, 0.7071068]
    grasps:
      top: [0.02, 0, 0.025, 0, 1, 0, 0]
      side: [-0.02, 0, -0.03, 0, 0.7071068, 0, 0.7071068]
      flat: [0.02, 0, 0.02, 0.5, 0.5, -0.5, 0.5]
    home: {region: home_J, stance: lying, yaw: [0, 0]}
  - name: box                 # the levitation box, 6 x 6 x 10 cm, frame at its centre
    parts: [{box: [0.06, 0.06, 0.10]}]
    mass: 0.3
    color: [0.2, 0.4, 0.85, 1]
    stances: {upright: [0, 0, 0, 1]}
    grasps:
      top: [0, 0, 0.035, 0, 1, 0, 0]
    home: {region: box_home, stance: upright, yaw: [0, 0]}

regions:
  platform: {surface: platform, x: [0.36, 0.60], y: [0.08, 0.26]}          # letters, clear of the box
  workspace: {surface: platform, x: [0.36, 0.60], y: [0.06, 0.26]}
  home_L: {surface: platform, x: [0.36, 0.36], y: [0.26, 0.26]}
  home_C: {surface: platform, x: [0.60, 0.60], y: [0.26, 0.26]}
  home_J: {surface: platform, x: [0.60, 0.60], y: [0.09, 0.09]}
  box_home: {surface: platform, x: [0.45, 0.45], y: [-0.115, -0.115]}
  box_area: {surface: platform, x: [0.40, 0.50], y: [-0.14, -0.09]}
  box_edge_L: {surface: box, x: [-0.003, 0.003], y: [-0.027, -0.023]}     # standing, overhanging the box's -y side
  box_edge_C: {surface: box, x: [-0.003, 0.003], y: [-0.022, -0.018]}     # (each letter as far as it
  box_edge_J: {surface: box, x: [-0.003, 0.003], y: [-0.027, -0.023]}     #  stays standing)
  box_middle: {surface: box, x: [-0.003, 0.003], y: [-0.003, 0.003]}      # lying on the box
  box_top: {surface: box, x: [-0.03, 0.03], y: [-0.03, 0.03]}
  on_L: {surface: letter_L, x: [-0.004, 0.004], y: [-0.004, 0.004]}      # stacked on letter_L
  on_C: {surface: letter_C, x: [-0.004, 0.004], y: [-0.004, 0.004]}      # stacked on letter_C
  on_J: {surface: letter_J, x: [-0.004, 0.004], y: [-0.004, 0.004]}      # stacked on letter_J

problems:   # the letters anywhere on the platform, standing or lying; goals may stack C on L and J on C
  initial:
    letter_L: [{region: platform, stance: standing}, {region: platform, stance: lying}]
    letter_C: [{region: platform, stance: standing}, {region: platform, stance: lying}]
    letter_J: [{region: platform, stance: standing}, {region: platform, stance: lying}]
  goal:
    letter_L: [{region: platform, stance: standing}, {region: platform, stance: lying}]
    letter_C: [{region: platform, stance: standing}, {region: platform, stance: lying},
               {region: on_L, stance: lying}]
    letter_J: [{region: platform, stance: standing}, {region: platform, stance: lying},
               {region: on_C, stance: lying}]

skills:
  - name: Pi_St_L
    description: pick the standing letter_L from the top
    objects: [letter_L]
    demo:
      count: 24
      start: {letter_L: {region: [platform, box_middle], stance: standing}}
      steps:
        - {move: {grasp: [letter_L, top], offset: [0, 0, 0.10]}, gripper: 0.05, duration: 1.6}
        - {move: {grasp: [letter_L, top]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {letter_L: {held: true}}

  - name: Pi_Si_L
    description: pick the standing letter_L from the side where its foot overhangs the box
    objects: [letter_L, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter_L: {region: box_edge_L, stance: standing, yaw: [-1.65, -1.49]}}
      steps:
        - {move: {grasp: [letter_L, side], back: 0.07, offset: [0, 0, 0.10]}, gripper: open, duration: 1.8}
        - {move: {grasp: [letter_L, side], back: 0.07}, duration: 0.8}
        - {move: {grasp: [letter_L, side]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.03}, duration: 0.6}
      expect: {letter_L: {held: true}}

  - name: Pi_Fl_L
    description: pick the lying letter_L from the top (also from the box or another letter)
    objects: [letter_L]
    demo:
      count: 24
      start: {letter_L: {region: [platform, box_middle], stance: lying}}
      steps:
        - {move: {grasp: [letter_L, flat], offset: [0, 0, 0.10]}, gripper: 0.05, duration: 1.6}
        - {move: {grasp: [letter_L, flat]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {letter_L: {held: true}}

  - name: Re_St2Fl_L
    description: lay the side-grasped standing letter_L down on the box
    objects: [letter_L, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter_L: {region: box_edge_L, stance: standing, yaw: [-1.65, -1.49]}}
      after: [Pi_Si_L]
      steps:
        - {move: {carry: {object: letter_L, stance: lying, height: 0.05}}, duration: 1.6}
        - {move: {carry: {object: letter_L, stance: lying, height: 0.004}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.08}, duration: 1.0}
      expect: {letter_L: {held: false, stance: lying, region: box_top}}

  - name: Re_Fl2St_L
    description: stand the top-grasped lying letter_L up on the box
    objects: [letter_L, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter_L: {region: box_middle, stance: lying, yaw: [3.06, 3.22]}}
      after: [Pi_Fl_L]
      steps:
        - {move: {carry: {object: letter_L, stance: standing, height: 0.03}}, duration: 1.6}
        - {move: {carry: {object: letter_L, stance: standing, height: 0.004}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.08}, duration: 1.0}
        - {move: {lift: 0.12}, duration: 0.8}   # the hand spans 10 cm across its fingers
      expect: {letter_L: {held: false, stance: standing, region: box_top}}

  - name: Ro_St_L
    description: turn the held standing letter_L to a yaw
    objects: [letter_L]
    free: [{name: yaw, kind: yaw, range: [-3.14159, 3.14159]}]
    demo:
      count: 24
      start: {letter_L: {region: [platform, box_middle], stance: standing}}
      after: [Pi_St_L]
      steps:
        - {move: {carry: {object: letter_L, yaw: yaw, height: 0.12}}, duration: 2.5}
      expect: {letter_L: {held: true, yaw: yaw}}

  - name: Ro_Fl_L
    description: turn the held lying letter_L to a yaw
    objects: [letter_L]
    free: [{name: yaw, kind: yaw, range: [-3.14159, 3.14159]}]
    demo:
      count: 24
      start: {letter_L: {region: [platform, box_middle], stance: lying}}
      after: [Pi_Fl_L]
      steps:
        - {move: {carry: {object: letter_L, yaw: yaw, height: 0.12}}, duration: 2.5}
      expect: {letter_L: {held: true, yaw: yaw}}

  - name: Tr_St_L
    description: put the held standing letter_L down at a position
    objects: [letter_L]
    free: [{name: target, kind: position, region: [workspace, box_edge_L, box_middle]}]
    demo:
      count: 24
      start: {letter_L: {region: [platform, box_middle], stance: standing}}
      after: [Pi_St_L]
      steps:
        - {move: {carry: {object: letter_L, position: target, height: 0.12}}, duration: 1.8}   # above standing letters
        - {move: {carry: {object: letter_L, position: target, height: 0.04}}, duration: 0.8}
        - {move: {carry: {object: letter_L, position: target, height: 0.004}}, duration: 0.8}
        - {gripper: 0.05, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {letter_L: {held: false, stance: standing, position: target}}

  - name: Tr_Fl_L
    description: put the held lying letter_L down at a position, possibly on another lying letter
    objects: [letter_L]
    free: [{name: target, kind: position, region: [workspace, box_middle, on_C, on_J]}]
    demo:
      count: 24
      start: {letter_L: {region: [platform, box_middle], stance: lying}}
      after: [Pi_Fl_L]
      steps:
        - {move: {carry: {object: letter_L, position: target, height: 0.12}}, duration: 1.8}   # above standing letters
        - {move: {carry: {object: letter_L, position: target, height: 0.04}}, duration: 0.8}
        - {move: {carry: {object: letter_L, position: target, height: 0.004}}, duration: 0.8}
        - {gripper: 0.05, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {letter_L: {held: false, stance: lying, position: target}}

  - name: Pi_St_C
    description: pick the standing letter_C from the top
    objects: [letter_C]
    demo:
      count: 24
      start: {letter_C: {region: [platform, box_middle], stance: standing}}
      steps:
        - {move: {grasp: [letter_C, top], offset: [0, 0, 0.10]}, gripper: 0.05, duration: 1.6}
        - {move: {grasp: [letter_C, top]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {letter_C: {held: true}}

  - name: Pi_Si_C
    description: pick the standing letter_C from the side where its foot overhangs the box
    objects: [letter_C, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter_C: {region: box_edge_C, stance: standing, yaw: [-1.65, -1.49]}}
      steps:
        - {move: {grasp: [letter_C, side], back: 0.07, offset: [0, 0, 0.10]}, gripper: open, duration: 1.8}
        - {move: {grasp: [letter_C, side], back: 0.07}, duration: 0.8}
        - {move: {grasp: [letter_C, side]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.03}, duration: 0.6}
      expect: {letter_C: {held: true}}

  - name: Pi_Fl_C
    description: pick the lying letter_C from the top (also from the box or another letter)
    objects: [letter_C]
    demo:
      count: 24
      start: {letter_C: {region: [platform, box_middle], stance: lying}}
      steps:
        - {move: {grasp: [letter_C, flat], offset: [0, 0, 0.10]}, gripper: 0.045, duration: 1.6}
        - {move: {grasp: [letter_C, flat]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {letter_C: {held: true}}

  - name: Re_St2Fl_C
    description: lay the side-grasped standing letter_C down on the box
    objects: [letter_C, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter_C: {region: box_edge_C, stance: standing, yaw: [-1.65, -1.49]}}
      after: [Pi_Si_C]
      steps:
        - {move: {carry: {object: letter_C, stance: lying, height: 0.05}}, duration: 1.6}
        - {move: {carry: {object: letter_C, stance: lying, height: 0.004}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.08}, duration: 1.0}
      expect: {letter_C: {held: false, stance: lying, region: box_top}}

  - name: Re_Fl2St_C
    description: stand the top-grasped lying letter_C up on the box
    objects: [letter_C, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter_C: {region: box_middle, stance: lying, yaw: [3.06, 3.22]}}
      after: [Pi_Fl_C]
      steps:
        - {move: {carry: {object: letter_C, stance: standing, height: 0.03}}, duration: 1.6}
        - {move: {carry: {object: letter_C, stance: standing, height: 0.004}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.08}, duration: 1.0}
        - {move: {lift: 0.12}, duration: 0.8}   # the hand spans 10 cm across its fingers
      expect: {letter_C: {held: false, stance: standing, region: box_top}}

  - name: Ro_St_C
    description: turn the held standing letter_C to a yaw
    objects: [letter_C]
    free: [{name: yaw, kind: yaw, range: [-3.14159, 3.14159]}]
    demo:
      count: 24
      start: {letter_C: {region: [platform, box_middle], stance: standing}}
      after: [Pi_St_C]
      steps:
        - {move: {carry: {object: letter_C, yaw: yaw, height: 0.12}}, duration: 2.5}
      expect: {letter_C: {held: true, yaw: yaw}}

  - name: Ro_Fl_C
    description: turn the held lying letter_C to a yaw
    objects: [letter_C]
    free: [{name: yaw, kind: yaw, range: [-3.14159, 3.14159]}]
    demo:
      count: 24
      start: {letter_C: {region: [platform, box_middle], stance: lying}}
      after: [Pi_Fl_C]
      steps:
        - {move: {carry: {object: letter_C, yaw: yaw, height: 0.12}}, duration: 2.5}
      expect: {letter_C: {held: true, yaw: yaw}}

  - name: Tr_St_C
    description: put the held standing letter_C down at a position
    objects: [letter_C]
    free: [{name: target, kind: position, region: [workspace, box_edge_C, box_middle]}]
    demo:
      count: 24
      start: {letter_C: {region: [platform, box_middle], stance: standing}}
      after: [Pi_St_C]
      steps:
        - {move: {carry: {object: letter_C, position: target, height: 0.12}}, duration: 1.8}   # above standing letters
        - {move: {carry: {object: letter_C, position: target, height: 0.04}}, duration: 0.8}
        - {move: {carry: {object: letter_C, position: target, height: 0.004}}, duration: 0.8}
        - {gripper: 0.05, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {letter_C: {held: false, stance: standing, position: target}}

  - name: Tr_Fl_C
    description: put the held lying letter_C down at a position, possibly on another lying letter
    objects: [letter_C]
    free: [{name: target, kind: position, region: [workspace, box_middle, on_L, on_J]}]
    demo:
      count: 24
      start: {letter_C: {region: [platform, box_middle], stance: lying}}
      after: [Pi_Fl_C]
      steps:
        - {move: {carry: {object: letter_C, position: target, height: 0.12}}, duration: 1.8}   # above standing letters
        - {move: {carry: {object: letter_C, position: target, height: 0.04}}, duration: 0.8}
        - {move: {carry: {object: letter_C, position: target, height: 0.004}}, duration: 0.8}
        - {gripper: 0.05, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {letter_C: {held: false, stance: lying, position: target}}

  - name: Pi_St_J
    description: pick the standing letter_J from the top
    objects: [letter_J]
    demo:
      count: 24
      start: {letter_J: {region: [platform, box_middle], stance: standing}}
      steps:
        - {move: {grasp: [letter_J, top], offset: [0, 0, 0.10]}, gripper: 0.05, duration: 1.6}
        - {move: {grasp: [letter_J, top]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {letter_J: {held: true}}

  - name: Pi_Si_J
    description: pick the standing letter_J from the side where its foot overhangs the box
    objects: [letter_J, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter_J: {region: box_edge_J, stance: standing, yaw: [1.49, 1.65]}}
      steps:
        - {move: {grasp: [letter_J, side], back: 0.07, offset: [0, 0, 0.10]}, gripper: open, duration: 1.8}
        - {move: {grasp: [letter_J, side], back: 0.07}, duration: 0.8}
        - {move: {grasp: [letter_J, side]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.03}, duration: 0.6}
      expect: {letter_J: {held: true}}

  - name: Pi_Fl_J
    description: pick the lying letter_J from the top (also from the box or another letter)
    objects: [letter_J]
    demo:
      count: 24
      start: {letter_J: {region: [platform, box_middle], stance: lying}}
      steps:
        - {move: {grasp: [letter_J, flat], offset: [0, 0, 0.10]}, gripper: 0.05, duration: 1.6}
        - {move: {grasp: [letter_J, flat]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {letter_J: {held: true}}

  - name: Re_St2Fl_J
    description: lay the side-grasped standing letter_J down on the box
    objects: [letter_J, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter_J: {region: box_edge_J, stance: standing, yaw: [1.49, 1.65]}}
      after: [Pi_Si_J]
      steps:
        - {move: {carry: {object: letter_J, stance: lying, height: 0.05}}, duration: 1.6}
        - {move: {carry: {object: letter_J, stance: lying, height: 0.004}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.08}, duration: 1.0}
      expect: {letter_J: {held: false, stance: lying, region: box_top}}

  - name: Re_Fl2St_J
    description: stand the top-grasped lying letter_J up on the box
    objects: [letter_J, box]
    demo:
      count: 24
      start: {box: {region: box_area, stance: upright, yaw: [-0.2, 0.2]},
              letter_J: {region: box_middle, stance: lying, yaw: [3.06, 3.22]}}
      after: [Pi_Fl_J]
      steps:
        - {move: {carry: {object: letter_J, stance: standing, height: 0.03}}, duration: 1.6}
        - {move: {carry: {object: letter_J, stance: standing, height: 0.004}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.08}, duration: 1.0}
        - {move: {lift: 0.12}, duration: 0.8}   # the hand spans 10 cm across its fingers
      expect: {letter_J: {held: false, stance: standing, region: box_top}}

  - name: Ro_St_J
    description: turn the held standing letter_J to a yaw
    objects: [letter_J]
    free: [{name: yaw, kind: yaw, range: [-3.14159, 3.14159]}]
    demo:
      count: 24
      start: {letter_J: {region: [platform, box_middle], stance: standing}}
      after: [Pi_St_J]
      steps:
        - {move: {carry: {object: letter_J, yaw: yaw, height: 0.12}}, duration: 2.5}
      expect: {letter_J: {held: true, yaw: yaw}}

  - name: Ro_Fl_J
    description: turn the held lying letter_J to a yaw
    objects: [letter_J]
    free: [{name: yaw, kind: yaw, range: [-3.14159, 3.14159]}]
    demo:
      count: 24
      start: {letter_J: {region: [platform, box_middle], stance: lying}}
      after: [Pi_Fl_J]
      steps:
        - {move: {carry: {object: letter_J, yaw: yaw, height: 0.12}}, duration: 2.5}
      expect: {letter_J: {held: true, yaw: yaw}}

  - name: Tr_St_J
    description: put the held standing letter_J down at a position
    objects: [letter_J]
    free: [{name: target, kind: position, region: [workspace, box_edge_J, box_middle]}]
    demo:
      count: 24
      start: {letter_J: {region: [platform, box_middle], stance: standing}}
      after: [Pi_St_J]
      steps:
        - {move: {carry: {object: letter_J, position: target, height: 0.12}}, duration: 1.8}   # above standing letters
        - {move: {carry: {object: letter_J, position: target, height: 0.04}}, duration: 0.8}
        - {move: {carry: {object: letter_J, position: target, height: 0.004}}, duration: 0.8}
        - {gripper: 0.05, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {letter_J: {held: false, stance: standing, position: target}}

  - name: Tr_Fl_J
    description: put the held lying letter_J down at a position, possibly on another lying letter
    objects: [letter_J]
    free: [{name: target, kind: position, region: [workspace, box_middle, on_L, on_C]}]
    demo:
      count: 24
      start: {letter_J: {region: [platform, box_middle], stance: lying}}
      after: [Pi_Fl_J]
      steps:
        - {move: {carry: {object: letter_J, position: target, height: 0.12}}, duration: 1.8}   # above standing letters
        - {move: {carry: {object: letter_J, position: target, height: 0.04}}, duration: 0.8}
        - {move: {carry: {object: letter_J, position: target, height: 0.004}}, duration: 0.8}
        - {gripper: 0.05, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {letter_J: {held: false, stance: lying, position: target}}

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

  - name: Reset
    description: send the arm home
    objects: []
    precondition: {components: 3}   # its starts, after 13 skills, would be split too thin
    demo:
      count: 180
      setups: preceding   # from wherever each skill that can precede it leaves the arm
      steps:   # up first: beside a letter just stood up on the box, going home straight sweeps it off
        - {move: {lift: 0.10}, gripper: open, duration: 0.8}
        - {move: {home: true}, gripper: open, duration: 2.5}
