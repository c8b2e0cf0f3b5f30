# T2 -- overtaking in a narrow channel (COLREG Rules 9 and 13). The observer follows the slow
# target along a 14 m channel with a gentle bend and overtakes it on the target's port side.
id: T2-channel-overtaking-v1
domain: marine
summary: "Overtaking in a narrow channel (COLREG Rules 9, 13): keep course, yield to starboard, or something unusual?"
description: >-
  A 14 m wide two-way channel with a gentle bend joins two basins of a lake. The target ASV
  proceeds slowly (about 0.5 m/s) in the starboard half of the channel; the observer follows
  faster and overtakes it on the target's port side. The target usually keeps its course or
  yields further to starboard; rarely it accelerates for a moment before yielding, or weaves an
  S-curve within the starboard half of the channel.
dt_s: 2.0
horizon_s: 60.0
map:
  bounds: [-100.0, 40.0, 330.0, 185.0]
  navigable:
    - kind: polygon
      name: channel
      exterior: [[-40.0, 93.0], [90.4, 93.0], [176.0, 103.1], [261.2, 118.1], [258.8, 131.9],
                 [174.0, 116.9], [89.6, 107.0], [-40.0, 107.0]]
    - kind: polygon
      name: west basin
      exterior: [[-92, 58], [-52, 50], [-36, 76], [-36, 124], [-50, 150], [-90, 146], [-99, 100]]
    - kind: polygon
      name: east basin
      exterior: [[255, 100], [292, 88], [322, 110], [324, 168], [282, 178], [250, 150]]
  obstacles:
    - {kind: circle, name: fountain west basin, center: [-72, 100], radius_m: 2.5}
    - {kind: circle, name: fountain east basin, center: [292, 145], radius_m: 2.5}
  restricted:
    - {kind: circle, name: west spray zone, center: [-72, 100], radius_m: 10.0}
    - {kind: circle, name: east spray zone, center: [292, 145], radius_m: 10.0}
    - kind: polygon
      name: swimming area
      exterior: [[298, 104], [318, 112], [318, 130], [300, 126]]
  lanes:
    - id: channel
      kind: channel
      centerline: [[-40, 100], [90, 100], [175, 110], [260, 125]]
      width_m: 14.0
      direction: both
target:
  limits: {max_speed_mps: 1.029, max_accel_mps2: 0.15, min_turn_radius_m: 4.0}
  footprint: {length_m: 1.8, width_m: 0.9}
  initial: {x: 30.0, y: 97.0, heading_deg: 0.0, speed_mps: 0.5}
  initial_jitter: {x: 2.0, y: 0.4, heading_deg: 1.5, speed_mps: 0.04}
  # Policies (sim/policies.py): `path` follows the lane `lane` at a lateral offset
  # `lateral` = [[t_s, metres to port (+) / starboard (-) of the centre line]] and speed
  # `speed` = [[t_s, speed_mps]], linearly interpolated; `time_jitter_s` shifts the schedule.
  behaviours:
    - name: keep_course
      weight: 0.45
      params: {mode: path, lane: channel, lateral: [[0, -3.0]], speed: [[0, 0.5]]}
    - name: yield_starboard
      weight: 0.35
      params: {mode: path, lane: channel, lateral: [[0, -3.0], [30, -3.0], [60, -5.3]], speed: [[0, 0.5], [30, 0.5], [60, 0.4]], time_jitter_s: 15}
    - name: accelerate_then_yield
      weight: 0.1
      rare: true
      params: {mode: path, lane: channel, lateral: [[0, -3.0], [45, -3.0], [75, -5.3]], speed: [[0, 0.5], [8, 0.5], [22, 0.85], [34, 0.85], [52, 0.45]], time_jitter_s: 6}
    - name: s_curve
      weight: 0.1
      rare: true
      params: {mode: path, lane: channel, lateral: [[0, -3.0], [20, -2.0], [45, -5.3], [70, -2.0], [95, -5.3], [120, -2.0], [145, -5.0]], speed: [[0, 0.5], [15, 0.6]], time_jitter_s: 8}
observer:
  footprint: {length_m: 1.8, width_m: 0.9}
  plan:
    # Starboard half behind the target, across to the port half, past, and back to starboard.
    waypoints: [[-5, 97], [18, 97], [40, 103], [89.8, 103], [118, 106.3], [140, 104.8], [175.4, 107.0], [260.5, 122.0]]
    speed_mps: 0.95
rules:
  - id: colreg.r9
    text: >-
      Narrow channel: a vessel proceeding along a narrow channel keeps as near to the outer limit
      of the channel on its starboard side as is safe and practicable. The target's centre must not
      be more than the tolerance to port of the channel centre line.
    params: {port_tolerance_m: 1.0}
  - id: colreg.r13
    text: >-
      Overtaking: any vessel overtaking another keeps out of the way of the vessel being overtaken.
      If the target overtakes the observer it must keep clear of it.
    params: {range_m: 100.0, clear_m: 5.0}
  - id: sep.observer
    text: The target keeps at least the minimum separation from the observer at all times.
    params: {min_sep_m: 4.0}
observation:
  first_time_s: 0.0
  min_interval_s: 4.0
  max_interval_s: 12.0
  position_sigma_m: 0.5
  dropout_prob: 0.15
  n_updates: 5
evaluation:
  # Calibrated in docs/protocol.md (python -m trace_forecast.evaluate.calibrate).
  epsilon_m: 5.5
  n_hypotheses: 128
  max_calls: 12
  lattice: {segments: 5, dedup_cell_m: 1.0, dedup_heading_deg: 10, dedup_speed_mps: 0.25}
