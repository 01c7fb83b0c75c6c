# The maze (paper Figs. 7, 15, 16): a central room with four doorways, and wall spurs
# from the arena's edges. Walls are segments of half-thickness 2 (4 units thick). Doorways and
# corridors are at least 30 units wide. Goal "near" stands 20-30 units from the nearest wall
# (paper Fig. 15); goal "far" is the room's centre, 40-80 units from every wall (Fig. 16).
name: maze
description: Central room with four doorways and six wall spurs; avoidance test and navigation.
size: [270, 350]
walls: true
obstacles:
  # the room, x 80-200, y 100-210, as four L-shaped corners
  - {type: polyline, points: [[80, 135], [80, 100], [120, 100]], radius: 2}
  - {type: polyline, points: [[160, 100], [200, 100], [200, 135]], radius: 2}
  - {type: polyline, points: [[200, 175], [200, 210], [160, 210]], radius: 2}
  - {type: polyline, points: [[120, 210], [80, 210], [80, 175]], radius: 2}
  # spurs from the arena walls
  - {type: segment, a: [0, 290], b: [60, 290], radius: 2}
  - {type: segment, a: [150, 350], b: [150, 280], radius: 2}
  - {type: segment, a: [270, 250], b: [225, 250], radius: 2}
  - {type: segment, a: [130, 0], b: [130, 55], radius: 2}
  - {type: segment, a: [270, 60], b: [230, 60], radius: 2}
  - {type: segment, a: [0, 150], b: [45, 150], radius: 2}
starts:
  nav_1: {x: 25,  y: 327, heading_deg: -90}
  nav_2: {x: 26,  y: 58,  heading_deg: 90}
  nav_3: {x: 101, y: 237, heading_deg: 90}
  nav_4: {x: 253, y: 23,  heading_deg: 90}
goals:
  near: {x: 245, y: 305}
  far:  {x: 140, y: 155}
default_goal: far
