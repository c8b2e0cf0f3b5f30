# T4 -- overtaking on a two-lane two-way urban road. The observer follows the target and is about
# to overtake it in the oncoming lane. Driving on the right; lanes 3.5 m; a paved shoulder south.
id: T4-two-lane-overtaking-v1
domain: road
summary: "Overtaking on a two-lane road: will the target keep lane, slow down, move right, or accelerate?"
description: >-
  A straight two-lane two-way road between building blocks, eastbound lane on the south side with
  a 2.5 m paved shoulder beside it. The target drives east at about 11 m/s; the observer follows at
  15 m/s and pulls out into the westbound lane to overtake. The target usually keeps its lane and
  speed; it may slow down (longitudinal), move right within its lane or onto the shoulder
  (lateral), or both; rarely it accelerates. The target itself never overtakes.
dt_s: 0.25
horizon_s: 7.5
map:
  bounds: [0.0, -40.0, 420.0, 40.0]
  navigable:
    - kind: polygon
      name: road with south shoulder
      exterior: [[0, -6.0], [420, -6.0], [420, 3.5], [0, 3.5]]
  obstacles:
    - {kind: rect, name: block N1, center: [40, 22], length_m: 60.0, width_m: 26.0}
    - {kind: rect, name: block N2, center: [125, 20], length_m: 90.0, width_m: 22.0}
    - {kind: rect, name: block N3, center: [215, 23], length_m: 70.0, width_m: 28.0}
    - {kind: rect, name: block N4, center: [300, 21], length_m: 80.0, width_m: 24.0}
    - {kind: rect, name: block N5, center: [385, 22], length_m: 70.0, width_m: 26.0}
    - {kind: rect, name: block S1, center: [55, -25], length_m: 90.0, width_m: 26.0}
    - {kind: rect, name: block S2, center: [150, -24], length_m: 80.0, width_m: 24.0}
    - {kind: rect, name: block S3, center: [240, -26], length_m: 80.0, width_m: 28.0}
    - {kind: rect, name: block S4, center: [335, -24], length_m: 90.0, width_m: 24.0}
  restricted: []
  lanes:
    - {id: eastbound, kind: lane, centerline: [[0, -1.75], [420, -1.75]], width_m: 3.5, direction: forward}
    - {id: westbound, kind: lane, centerline: [[0, 1.75], [420, 1.75]], width_m: 3.5, direction: backward}
target:
  limits: {max_speed_mps: 15.0, max_accel_mps2: 3.0, min_turn_radius_m: 5.0, max_yaw_rate_radps: 0.6}
  footprint: {length_m: 4.5, width_m: 1.8}
  initial: {x: 40.0, y: -1.75, heading_deg: 0.0, speed_mps: 11.0}
  initial_jitter: {x: 2.0, y: 0.2, heading_deg: 0.5, speed_mps: 0.4}
  # Policies (sim/policies.py): `path` follows the lane `lane` at `lateral` = [[t_s, metres left (+)
  # / right (-) of the centre line]] with speed `speed` = [[t_s, speed_mps]].
  behaviours:
    - name: keep_lane_and_speed
      weight: 0.4
      params: {mode: path, lane: eastbound, lateral: [[0, 0.0]], speed: [[0, 11.0]]}
    - name: slow_down
      weight: 0.2
      params: {mode: path, lane: eastbound, lateral: [[0, 0.0]], speed: [[0, 11.0], [3.0, 11.0], [6.0, 6.5]], time_jitter_s: 1.5}
    - name: move_right_in_lane
      weight: 0.15
      params: {mode: path, lane: eastbound, lateral: [[0, 0.0], [3.0, 0.0], [5.5, -0.8]], speed: [[0, 11.0]], time_jitter_s: 1.5}
    - name: slow_and_move_to_shoulder
      weight: 0.17
      params: {mode: path, lane: eastbound, lateral: [[0, 0.0], [3.0, 0.0], [6.5, -3.0]], speed: [[0, 11.0], [3.0, 11.0], [6.0, 7.0]], time_jitter_s: 1.5}
    - name: accelerate
      weight: 0.08
      rare: true
      params: {mode: path, lane: eastbound, lateral: [[0, 0.0]], speed: [[0, 11.0], [3.0, 11.0], [4.5, 13.0]], time_jitter_s: 1.0}
observer:
  footprint: {length_m: 4.5, width_m: 1.8}
  plan:
    waypoints: [[18, -1.75], [25, -1.75], [55, 1.75], [265, 1.75], [290, -1.75], [440, -1.75]]
    speed_mps: 15.0
rules:
  - id: road.wrong_way
    text: >-
      Drive on the right: the target must not drive in a lane against its direction of travel. It
      does not overtake here, so no time in the oncoming lane is allowed.
    params: {max_contraflow_s: 0.0}
  - id: sep.observer
    text: The target keeps at least the minimum separation from the observer at all times.
    params: {min_sep_m: 3.0}
observation:
  first_time_s: 0.0
  min_interval_s: 0.5
  max_interval_s: 1.5
  position_sigma_m: 0.3
  dropout_prob: 0.15
  n_updates: 5
evaluation:
  # Calibrated in docs/protocol.md (python -m trace_forecast.evaluate.calibrate).
  epsilon_m: 4.0
  n_hypotheses: 128
  max_calls: 12
  lattice:
    segments: 5
    # Fine levels near 0: lane keeping needs corrections of a few hundredths of a radian.
    curvature_levels: [-1.0, -0.3, -0.1, 0.0, 0.1, 0.3, 1.0]
    dedup_cell_m: 1.0
    dedup_heading_deg: 5
    dedup_speed_mps: 1.0
