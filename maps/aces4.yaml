image: aces4.pgm
resolution: 0.05
origin:
- 0.0
- 0.0
- 0.0
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
mode: trinary
soda:
  name: aces4
  description: 'ACES-4th-floor-like floor (Provost 2007, Sec. 4.3, Fig. 4.4; drawn
    by the project, the original map is not public): 40 m x 35 m, a ring of 2 m outer
    corridors, a 9 m round atrium with 2.2 m corridors into it from west, east and
    north and a dead end to the south, two 1.8 m cross corridors, an alcove; T and
    L intersections, eight junctions. Task (Fig. 6.8): centre-right intersection to
    the lower-left corner.'
  corridor_widths_m:
    ring: 2.0
    atrium_arms: 2.2
    cross: 1.8
  atrium:
    centre:
    - 18.0
    - 19.5
    diameter_m: 9.0
  intersections:
  - name: centre_right
    kind: T
    xy:
    - 38.7
    - 19.5
  - name: east_cross
    kind: T
    xy:
    - 29.0
    - 19.5
  - name: atrium
    kind: X
    xy:
    - 18.0
    - 19.5
  - name: centre_left
    kind: T
    xy:
    - 1.3
    - 19.5
  - name: top_centre
    kind: T
    xy:
    - 18.0
    - 33.7
  - name: upper_centre
    kind: T
    xy:
    - 18.0
    - 28.5
  - name: upper_left
    kind: T
    xy:
    - 1.3
    - 28.5
  - name: bottom_right
    kind: T
    xy:
    - 29.0
    - 1.3
  landmarks:
    dead_end:
    - 18.0
    - 8.0
    alcove:
    - 2.9
    - 10.0
    corners:
    - - 1.3
      - 1.3
    - - 38.7
      - 1.3
    - - 38.7
      - 33.7
    - - 1.3
      - 33.7
  targets:
    start:
    - 38.7
    - 19.5
    goal:
    - 1.3
    - 1.3
    centre_right:
    - 38.7
    - 19.5
    east_cross:
    - 29.0
    - 19.5
    atrium:
    - 18.0
    - 19.5
    centre_left:
    - 1.3
    - 19.5
    top_centre:
    - 18.0
    - 33.7
    upper_centre:
    - 18.0
    - 28.5
    upper_left:
    - 1.3
    - 28.5
    bottom_right:
    - 29.0
    - 1.3
  starts:
    start:
    - 38.7
    - 19.5
    - 180.0
  motor:
    drive_mps: 0.5
    turn_dps: 20.0
  tasks:
  - - start
    - goal
  robot_radius_m: 0.2
  goal_radius_m: 0.5
  xy_bin_m: 10.0
  timeout_steps: 30000
  explore_walk: tf
  path_estimates:
    start->goal:
      length_m: 52.07
      forward_steps: 1042
      turn_steps: 87
      primitive_actions: 1129
      step_m: 0.05
      turn_step_deg: 2.0
