# The avoidance generalisation and combined-navigation world (paper Figs. 5b and 14):
# many obstacles of several shapes (rectangles, circles, triangles, pentagons, a thick segment).
# Corridors are at least 30 units wide; the goal is reachable from every start.
name: complex
description: Ten obstacles of several shapes; avoidance test and combined navigation.
size: [270, 350]
walls: true
obstacles:
  - {type: circle, center: [112, 60], radius: 18}
  - {type: rectangle, center: [190, 105], size: [50, 24], angle_deg: 25}
  - {type: polygon, vertices: [[35, 95], [75, 100], [50, 130]]}
  - {type: polygon, vertices: [[152, 160], [137, 181], [112, 173], [112, 147], [137, 139]]}
  - {type: rectangle, center: [220, 200], size: [30, 50]}
  - {type: circle, center: [50, 230], radius: 18}
  - {type: segment, a: [95, 290], b: [155, 310], radius: 3}
  - {type: polygon, vertices: [[105, 235], [145, 220], [135, 255]]}
  - {type: rectangle, center: [20, 290], size: [40, 20]}
  - {type: polygon, vertices: [[235, 35], [270, 35], [270, 0], [250, 0]]}
starts:
  nav_1: {x: 27,  y: 28,  heading_deg: 0}
  nav_2: {x: 48,  y: 165, heading_deg: 0}
  nav_3: {x: 30,  y: 338, heading_deg: 90}
  nav_4: {x: 256, y: 55,  heading_deg: 90}
goals:
  goal: {x: 180, y: 262}
default_goal: goal
