# yaml-language-server: $schema=../schemas/cell.schema.json
# The industrial assembly of the GTN paper (Sec. VI-B): a cap, a peg, an assembly station and a pallet.
# Units m, rad, s; poses [x, y, z, qx, qy, qz, qw] in the world frame (robot base at the origin).
format: skillcell-cell
format_version: 1
name: assembly
description: A good cap goes standing onto the peg, inserted in the station first; a defective one lying into the pallet.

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
  - name: platform            # feeding and inspection platform, top at z = 0.05; its edge at y = -0.20
    parts: [{box: [0.36, 0.50, 0.05]}]
    pose: [0.48, 0.05, 0.025, 0, 0, 0, 1]
    color: [0.55, 0.45, 0.35, 1]
  - name: station             # assembly station: a 3 x 3 cm hole, 5 cm deep; top at z = 0.11
    parts:
      - {box: [0.08, 0.08, 0.01], at: [0, 0, 0.005]}
      - {box: [0.08, 0.025, 0.05], at: [0, 0.0275, 0.035]}
      - {box: [0.08, 0.025, 0.05], at: [0, -0.0275, 0.035]}
      - {box: [0.025, 0.03, 0.05], at: [0.0275, 0, 0.035]}
      - {box: [0.025, 0.03, 0.05], at: [-0.0275, 0, 0.035]}
    pose: [0.42, 0.17, 0.05, 0, 0, 0, 1]
    color: [0.3, 0.3, 0.35, 1]
  - name: pallet              # tray for defective caps, 12 x 12 cm inside, floor at z = 0.06, rim at 0.09
    parts:
      - {box: [0.14, 0.14, 0.01], at: [0, 0, 0.005]}
      - {box: [0.14, 0.01, 0.03], at: [0, 0.065, 0.025]}
      - {box: [0.14, 0.01, 0.03], at: [0, -0.065, 0.025]}
      - {box: [0.01, 0.12, 0.03], at: [0.065, 0, 0.025]}
      - {box: [0.01, 0.12, 0.03], at: [-0.065, 0, 0.025]}
    pose: [0.58, 0.18, 0.05, 0, 0, 0, 1]
    color: [0.2, 0.5, 0.3, 1]

objects:
  - name: cap                 # a square cup, 5 x 5 x 4 cm, open at the bottom (3 x 3 cm, 3.2 cm deep)
    parts:
      - {box: [0.05, 0.05, 0.008], at: [0, 0, 0.016]}
      - {box: [0.05, 0.01, 0.032], at: [0, 0.02, -0.004]}
      - {box: [0.05, 0.01, 0.032], at: [0, -0.02, -0.004]}
      - {box: [0.01, 0.03, 0.032], at: [0.02, 0, -0.004]}
      - {box: [0.01, 0.03, 0.032], at: [-0.02, 0, -0.004]}
    mass: 0.06
    symmetry: 4                 # square: the same turned by 90 degrees about its axis
    color: [0.75, 0.75, 0.8, 1]
    stances:
      standing: [0, 0, 0, 1]                    # opening down
      lying: [0.7071068, 0, 0, 0.7071068]       # on its side
    grasps:
      top: [0, 0, 0.01, 0, 1, 0, 0]
      side: [0.015, 0, 0, 0, -0.7071068, 0, 0.7071068]
      flat: [0, 0.01, 0, 0.5, 0.5, -0.5, 0.5]
    home: {region: platform, stance: standing, yaw: [0, 0]}
  - name: peg                 # a cylinder, 2.2 cm across, 8 cm long
    parts: [{cylinder: [0.011, 0.08]}]
    mass: 0.05
    color: [0.8, 0.6, 0.2, 1]
    stances: {standing: [0, 0, 0, 1]}
    grasps:
      top: [0, 0, 0.025, 0, 1, 0, 0]
    home: {region: peg_feed, stance: standing, yaw: [0, 0]}

regions:
  platform: {surface: platform, x: [0.36, 0.60], y: [-0.12, 0.0]}
  workspace: {surface: platform, x: [0.36, 0.60], y: [-0.19, 0.0]}
  edge: {surface: platform, x: [0.38, 0.45], y: [-0.197, -0.193]}          # standing, overhanging the edge
  edge_lying: {surface: platform, x: [0.38, 0.45], y: [-0.172, -0.168]}    # lying, near the edge
  peg_feed: {surface: platform, x: [0.55, 0.58], y: [0.02, 0.05]}
  hole: {surface: station, x: [0.42, 0.42], y: [0.17, 0.17], height: 0.06}      # the hole's floor
  peg_top: {surface: peg, x: [0, 0], y: [0, 0]}
  pallet: {surface: pallet, x: [0.58, 0.58], y: [0.18, 0.18]}
  pallet_inside: {surface: pallet, x: [0.53, 0.63], y: [0.13, 0.23]}

problems:   # a cap anywhere on the platform; it ends lying in the pallet (defective) or standing on the
  # peg, and the peg is always inserted into the station
  initial: {cap: [{region: platform, stance: standing}, {region: platform, stance: lying}]}
  goal:
    cap: [{region: pallet, stance: lying}, {region: peg_top, stance: standing}]   # Dr_Fl drops it there
    peg: [{region: hole, stance: standing}]

skills:
  - name: Pi_St
    description: pick a standing cap from the top
    objects: [cap]
    demo:
      start: {cap: {region: platform, stance: standing}}
      steps:
        - {move: {grasp: [cap, top], offset: [0, 0, 0.10]}, gripper: open, duration: 1.6}
        - {move: {grasp: [cap, top]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {cap: {held: true}}

  - name: Pi_Si
    description: pick a standing cap from the side; only where it overhangs the edge
    objects: [cap]
    demo:
      start: {cap: {region: edge, stance: standing, yaw: [-1.65, -1.49]}}
      steps:
        - {move: {grasp: [cap, side], back: 0.07, offset: [0, 0, 0.10]}, gripper: open, duration: 1.8}
        - {move: {grasp: [cap, side], back: 0.07}, duration: 0.8}
        - {move: {grasp: [cap, side]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.03}, duration: 0.6}
      expect: {cap: {held: true}}

  - name: Pi_Fl
    description: pick a lying cap from the top
    objects: [cap]
    demo:
      start: {cap: {region: platform, stance: lying}}
      steps:
        - {move: {grasp: [cap, flat], offset: [0, 0, 0.10]}, gripper: open, duration: 1.6}
        - {move: {grasp: [cap, flat]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
      expect: {cap: {held: true}}

  - name: Re_St2Fl
    description: lay a side-grasped standing cap down at the edge
    objects: [cap]
    demo:
      start: {cap: {region: edge, stance: standing, yaw: [-1.65, -1.49]}}
      after: [Pi_Si]
      steps:
        - {move: {carry: {object: cap, stance: lying, height: 0.04}}, duration: 1.6}
        - {move: {carry: {object: cap, stance: lying, height: 0.004}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.08}, duration: 1.0}
      expect: {cap: {held: false, stance: lying}}

  - name: Re_Fl2St
    description: stand a top-grasped lying cap up at the edge
    objects: [cap]
    demo:
      start: {cap: {region: edge_lying, stance: lying, yaw: [3.06, 3.22]}}
      after: [Pi_Fl]
      steps:
        - {move: {carry: {object: cap, stance: standing, height: 0.03}}, duration: 1.6}
        - {move: {carry: {object: cap, stance: standing, height: 0.004}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.08}, duration: 1.0}
      expect: {cap: {held: false, stance: standing}}

  - name: Tr_St
    description: put a held standing cap down at a position
    objects: [cap]
    free: [{name: target, kind: position, region: workspace}]
    demo:
      start: {cap: {region: platform, stance: standing}}
      after: [Pi_St]
      steps:
        - {move: {carry: {object: cap, position: target, height: 0.04}}, duration: 2.2}
        - {move: {carry: {object: cap, position: target, height: 0.004}}, duration: 0.8}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {cap: {held: false, stance: standing, position: target}}

  - name: In_Pg
    description: pick the peg and insert it into the assembly station
    objects: [peg]
    demo:
      start: {peg: {region: peg_feed, stance: standing}}
      steps:
        - {move: {grasp: [peg, top], offset: [0, 0, 0.10]}, gripper: open, duration: 1.6}
        - {move: {grasp: [peg, top]}, duration: 1.0}
        - {gripper: close, duration: 0.8}
        - {move: {lift: 0.12}, duration: 1.0}
        - {move: {carry: {object: peg, onto: hole, height: 0.08}}, duration: 1.6}
        - {move: {carry: {object: peg, onto: hole, height: 0.002}}, duration: 1.4}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {peg: {held: false, stance: standing, region: hole}}

  - name: At_St
    description: attach a held standing cap onto the inserted peg
    objects: [cap, peg]
    demo:
      start: {cap: {region: platform, stance: standing}, peg: {region: hole, stance: standing}}
      after: [Pi_St]
      steps:
        - {move: {carry: {object: cap, onto: peg_top, height: 0.02}}, duration: 2.0}
        - {move: {carry: {object: cap, onto: peg_top, height: -0.030}}, duration: 1.4}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {cap: {held: false, stance: standing, region: peg_top}}

  - name: Dr_Fl
    description: drop a held lying cap into the pallet
    objects: [cap]
    demo:
      start: {cap: {region: platform, stance: lying}}
      after: [Pi_Fl]
      steps:
        - {move: {carry: {object: cap, onto: pallet, height: 0.03}}, duration: 2.0}
        - {move: {carry: {object: cap, onto: pallet, height: -0.022}}, duration: 1.0}
        - {gripper: open, duration: 0.6}
        - {move: {retreat: 0.10}, duration: 1.0}
      expect: {cap: {held: false, stance: lying, region: pallet_inside}}

  - name: Reset
    description: send the arm home
    objects: []
    demo:
      count: 40
      setups: preceding   # from wherever each skill that can precede it leaves the arm
      steps:   # up first: beside an object just put down, going home straight could sweep it away
        - {move: {lift: 0.06}, gripper: open, duration: 0.6}
        - {move: {home: true}, gripper: open, duration: 2.5}
