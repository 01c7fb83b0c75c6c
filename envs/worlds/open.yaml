# The goal-seeking training world (paper Fig. 8): an empty walled arena.
# Lengths are map units (cm); headings are degrees, counter-clockwise from +x.
name: open
description: >-
  No obstacles; goal-seeking training from (49, 52, 0) and verification from four other poses.
  The paper leaves the headings of (106, 147) and (97, 108) unreadable; we use 90 and 180 degrees.
size: [270, 350]
walls: true
obstacles: []
starts:
  train:  {x: 49,  y: 52,  heading_deg: 0}
  test_1: {x: 41,  y: 38,  heading_deg: 0}
  test_2: {x: 248, y: 157, heading_deg: 0}
  test_3: {x: 106, y: 147, heading_deg: 90}
  test_4: {x: 97,  y: 108, heading_deg: 180}
goals:
  goal: {x: 190, y: 290}
default_goal: goal
