# T1 -- head-on encounter (COLREG Rule 14), open water of a lake with fountains.
# Observer and target ASVs approach on nearly reciprocal courses; the observer's own plan alters
# to starboard. Coordinates [m], x east, y north; headings in degrees counter-clockwise from +x.
id: T1-head-on-v1
domain: marine
summary: "Head-on encounter in open water (COLREG Rule 14): will the target alter to starboard?"
description: >-
  Two Surveyor-class ASVs meet on nearly reciprocal courses in the open part of a lake with
  fountains, a swimming area and a shoreline. The observer (heading east) alters course to
  starboard as Rule 14 prescribes. The target (heading west) usually alters to starboard too,
  sometimes keeps its course (the passing is still port to port), slows, or alters late or hard.
dt_s: 2.0
horizon_s: 60.0
map:
  bounds: [0.0, 0.0, 300.0, 220.0]
  navigable:
    - kind: polygon
      name: lake
      exterior: [[10, 22], [70, 10], [130, 6], [200, 10], [255, 18], [288, 48], [296, 100],
                 [292, 152], [272, 200], [210, 212], [150, 214], [85, 208], [38, 196],
                 [12, 160], [6, 100]]
  obstacles:
    - {kind: circle, name: fountain west, center: [62, 172], radius_m: 3.0}
    - {kind: circle, name: fountain south, center: [150, 40], radius_m: 3.0}
    - {kind: rect, name: jetty, center: [282, 80], length_m: 24.0, width_m: 4.0, heading_deg: 0.0}
  restricted:
    - {kind: circle, name: fountain west spray zone, center: [62, 172], radius_m: 12.0}
    - {kind: circle, name: fountain south spray zone, center: [150, 40], radius_m: 12.0}
    - kind: polygon
      name: swimming area
      exterior: [[232, 176], [268, 168], [272, 190], [240, 198]]
  lanes: []
target:
  limits: {max_speed_mps: 1.029, max_accel_mps2: 0.15, min_turn_radius_m: 4.0}
  footprint: {length_m: 1.8, width_m: 0.9}
  initial: {x: 230.0, y: 103.0, heading_deg: 180.0, speed_mps: 0.9}
  initial_jitter: {x: 3.0, y: 1.0, heading_deg: 1.5, speed_mps: 0.05}
  # Policies (sim/policies.py): `heading` = [[t_s, degrees to starboard of the initial course]],
  # `speed` = [[t_s, speed_mps]], linearly interpolated; `time_jitter_s` shifts the schedule per seed.
  behaviours:
    - name: alter_starboard
      weight: 0.5
      params: {mode: heading, heading: [[0, 0], [30, 0], [32, 25]], speed: [[0, 0.9]], time_jitter_s: 10}
    - name: keep_course
      weight: 0.2
      params: {mode: heading, heading: [[0, 0]], speed: [[0, 0.9]]}
    - name: slow_and_starboard
      weight: 0.18
      params: {mode: heading, heading: [[0, 0], [25, 0], [27, 15]], speed: [[0, 0.9], [25, 0.9], [40, 0.5]], time_jitter_s: 10}
    - name: late_starboard
      weight: 0.07
      rare: true
      params: {mode: heading, heading: [[0, 0], [62, 0], [64, 35]], speed: [[0, 0.9]], time_jitter_s: 6}
    - name: hard_starboard
      weight: 0.05
      rare: true
      params: {mode: heading, heading: [[0, 0], [35, 0], [38, 50]], speed: [[0, 0.9], [35, 0.9], [50, 0.6]], time_jitter_s: 8}
observer:
  footprint: {length_m: 1.8, width_m: 0.9}
  plan:
    waypoints: [[60, 100], [95, 100], [135, 85.5], [300, 85.5]]
    speed_mps: 0.9
rules:
  - id: colreg.r14
    text: >-
      Head-on situation: when two power-driven vessels meet on reciprocal or nearly reciprocal
      courses, each shall alter course to starboard so that they pass port to port. The target must
      not turn to port while the encounter lasts and must leave the observer on its port side.
    # doubt_deg: Rule 14(c), in doubt assume head-on: about 2 sigma of the estimate's heading at the
    # shortest observation interval (sqrt(2) * 0.5 m / (0.9 m/s * 4 s) = 11 deg); docs/world.md.
    params: {range_m: 200.0, head_on_sector_deg: 6.0, doubt_deg: 20.0, max_port_deg: 5.0}
  - id: sep.observer
    text: The target keeps at least the minimum separation from the observer at all times.
    params: {min_sep_m: 6.0}
observation:
  first_time_s: 0.0
  min_interval_s: 4.0
  max_interval_s: 12.0
  position_sigma_m: 0.5
  dropout_prob: 0.15
  n_updates: 5
evaluation:
  # Calibrated in docs/protocol.md (python -m trace_forecast.evaluate.calibrate).
  epsilon_m: 12.5
  n_hypotheses: 128
  max_calls: 12
  lattice: {segments: 5, dedup_cell_m: 2.5, dedup_heading_deg: 15, dedup_speed_mps: 0.25}
