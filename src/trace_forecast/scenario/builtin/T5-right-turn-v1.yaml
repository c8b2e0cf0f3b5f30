# T5 -- right-turn decision point: a four-way intersection of two-lane roads with a free right-turn
# slip lane in the south-west quadrant. The target approaches from the west with a slight rightward
# set-up; the observer comes the other way in the westbound lane. Driving on the right.
id: T5-right-turn-v1
domain: road
summary: "Right-turn decision point: free right turn through the slip lane, straight on, or slow down?"
description: >-
  Two two-lane two-way roads (lanes 3.5 m) cross at right angles between building blocks; a 4 m
  free right-turn slip lane leads from the eastbound lane into the southbound lane around a kerbed
  island. The target approaches eastbound at about 10 m/s, slightly right of its lane centre and
  angled a little to the right. It usually takes the free right turn; it may slow down first;
  rarely it goes straight on despite the rightward set-up. The observer drives west in the
  oncoming lane. Lane markings stop at the edge of the intersection box.
dt_s: 0.25
horizon_s: 7.5
map:
  bounds: [-120.0, -120.0, 120.0, 120.0]
  navigable:
    - {kind: rect, name: east-west road, center: [0, 0], length_m: 240.0, width_m: 7.0, heading_deg: 0.0}
    - {kind: rect, name: north-south road, center: [0, 0], length_m: 240.0, width_m: 7.0, heading_deg: 90.0}
    - kind: polygon
      name: slip lane
      exterior: [[-27.87, 0.25], [-24.44, 0.03], [-20.57, -0.75], [-17.31, -1.86], [-13.98, -3.48],
                 [-10.7, -5.67], [-7.94, -8.12], [-5.67, -10.7], [-3.6, -13.77], [-1.86, -17.31],
                 [-0.75, -20.57], [-0.01, -24.18], [0.25, -27.87], [-3.75, -28.13], [-3.96, -24.83],
                 [-4.58, -21.73], [-5.6, -18.72], [-7.01, -15.88], [-8.76, -13.24], [-10.86, -10.86],
                 [-13.24, -8.76], [-15.87, -7.01], [-18.72, -5.6], [-21.73, -4.58], [-24.83, -3.96],
                 [-28.13, -3.75]]
  obstacles:
    - kind: polygon
      name: kerbed island
      exterior: [[-4.0, -4.0], [-4.0, -12.5], [-5.9, -9.9], [-7.8, -7.8], [-9.9, -5.9], [-12.5, -4.0]]
    - {kind: rect, name: block NE, center: [35, 35], length_m: 50.0, width_m: 50.0}
    - {kind: rect, name: block NW, center: [-35, 35], length_m: 50.0, width_m: 50.0}
    - {kind: rect, name: block SE, center: [35, -35], length_m: 50.0, width_m: 50.0}
    - {kind: rect, name: block SW outer, center: [-50, -50], length_m: 40.0, width_m: 40.0}
    - {kind: rect, name: block SW corner, center: [-24, -22], length_m: 14.0, width_m: 10.0}
    - {kind: rect, name: block NE far, center: [95, 35], length_m: 40.0, width_m: 50.0}
    - {kind: rect, name: block SW far, center: [-95, -35], length_m: 40.0, width_m: 50.0}
    - {kind: rect, name: block NW far, center: [-95, 35], length_m: 40.0, width_m: 50.0}
    - {kind: rect, name: block SE far, center: [95, -35], length_m: 40.0, width_m: 50.0}
  restricted: []
  lanes:
    - {id: eastbound west arm, kind: lane, centerline: [[-120, -1.75], [-3.5, -1.75]], width_m: 3.5, direction: forward}
    - {id: westbound west arm, kind: lane, centerline: [[-120, 1.75], [-3.5, 1.75]], width_m: 3.5, direction: backward}
    - {id: eastbound east arm, kind: lane, centerline: [[3.5, -1.75], [120, -1.75]], width_m: 3.5, direction: forward}
    - {id: westbound east arm, kind: lane, centerline: [[3.5, 1.75], [120, 1.75]], width_m: 3.5, direction: backward}
    - {id: northbound south arm, kind: lane, centerline: [[1.75, -120], [1.75, -3.5]], width_m: 3.5, direction: forward}
    - {id: southbound south arm, kind: lane, centerline: [[-1.75, -120], [-1.75, -3.5]], width_m: 3.5, direction: backward}
    - {id: northbound north arm, kind: lane, centerline: [[1.75, 3.5], [1.75, 120]], width_m: 3.5, direction: forward}
    - {id: southbound north arm, kind: lane, centerline: [[-1.75, 3.5], [-1.75, 120]], width_m: 3.5, direction: backward}
    - id: slip lane
      kind: lane
      direction: forward
      width_m: 4.0
      centerline: [[-28.0, -1.75], [-24.57, -1.97], [-21.21, -2.64], [-17.95, -3.75], [-14.87, -5.27],
                   [-12.02, -7.17], [-9.44, -9.44], [-7.17, -12.02], [-5.27, -14.88], [-3.75, -17.95],
                   [-2.64, -21.21], [-1.97, -24.57], [-1.75, -28.0]]
target:
  limits: {max_speed_mps: 15.0, max_accel_mps2: 3.0, min_turn_radius_m: 5.0, max_yaw_rate_radps: 0.6}
  footprint: {length_m: 4.5, width_m: 1.8}
  initial: {x: -75.0, y: -2.25, heading_deg: -2.0, speed_mps: 10.0}
  initial_jitter: {x: 2.0, y: 0.15, heading_deg: 0.5, speed_mps: 0.4}
  # Policies (sim/policies.py): `path` follows the polyline `path` at `lateral` = [[t_s, metres left
  # (+) / right (-)]] with speed `speed` = [[t_s, speed_mps]].
  behaviours:
    - name: free_right_turn
      weight: 0.6
      params:
        mode: path
        path: [[-120, -1.75], [-28.0, -1.75], [-24.57, -1.97], [-21.21, -2.64], [-17.95, -3.75], [-14.87, -5.27],
               [-12.02, -7.17], [-9.44, -9.44], [-7.17, -12.02], [-5.27, -14.88], [-3.75, -17.95],
               [-2.64, -21.21], [-1.97, -24.57], [-1.75, -28.0], [-1.75, -120]]
        lateral: [[0, -0.5], [3.0, 0.0]]
        speed: [[0, 10.0], [1.0, 10.0], [3.5, 7.0]]
        time_jitter_s: 0.5
    - name: slow_then_right_turn
      weight: 0.28
      params:
        mode: path
        path: [[-120, -1.75], [-28.0, -1.75], [-24.57, -1.97], [-21.21, -2.64], [-17.95, -3.75], [-14.87, -5.27],
               [-12.02, -7.17], [-9.44, -9.44], [-7.17, -12.02], [-5.27, -14.88], [-3.75, -17.95],
               [-2.64, -21.21], [-1.97, -24.57], [-1.75, -28.0], [-1.75, -120]]
        lateral: [[0, -0.5], [3.0, 0.0]]
        speed: [[0, 10.0], [0.5, 10.0], [3.5, 4.5], [8.0, 6.0]]
        time_jitter_s: 0.5
    - name: straight_on
      weight: 0.12
      rare: true
      params: {mode: path, path: [[-120, -1.75], [120, -1.75]], lateral: [[0, -0.5], [2.5, -0.5], [5.0, 0.0]], speed: [[0, 10.0]], time_jitter_s: 0.5}
observer:
  footprint: {length_m: 4.5, width_m: 1.8}
  plan:
    waypoints: [[70, 1.75], [-140, 1.75]]
    speed_mps: 8.0
rules:
  - id: road.wrong_way
    text: >-
      Drive on the right: the target must not drive in a lane against its direction of travel
      (lane markings stop at the intersection box). No time in an oncoming lane is allowed.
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
  epsilon_m: 4.5
  n_hypotheses: 128
  max_calls: 12
  lattice:
    segments: 5
    # Fine levels near 0: lane keeping needs corrections of a few hundredths of a radian.
    curvature_levels: [-1.0, -0.3, -0.1, 0.0, 0.1, 0.3, 1.0]
    dedup_cell_m: 1.0
    dedup_heading_deg: 5
    dedup_speed_mps: 1.0
