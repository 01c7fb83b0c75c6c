# The avoidance training world (paper Figs. 5a and 13): four obstacles.
# Every corridor is at least 30 units wide and there are no pockets narrower than the robot's
# turning circle, so a robot that turns away from obstacles can wander it forever.
name: simple
description: Four obstacles; avoidance training and combined navigation from four paper starts.
size: [270, 350]
walls: true
obstacles:
  - {type: rectangle, center: [95, 100], size: [70, 40]}
  - {type: circle, center: [205, 125], radius: 28}
  - {type: polygon, vertices: [[50, 255], [115, 240], [90, 300]]}
  - {type: rectangle, center: [190, 220], size: [50, 30], angle_deg: 30}
starts:
  nav_1: {x: 96,  y: 176, heading_deg: 0}
  nav_2: {x: 31,  y: 32,  heading_deg: 0}
  nav_3: {x: 180, y: 41,  heading_deg: 0}
  nav_4: {x: 28,  y: 219, heading_deg: 90}
goals:
  goal: {x: 200, y: 295}
default_goal: goal
