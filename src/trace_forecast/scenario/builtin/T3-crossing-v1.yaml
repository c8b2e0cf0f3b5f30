# T3 -- crossing situation (COLREG Rules 15 and 17) at a right-angle junction of two channels.
# The target (westbound) is on the observer's starboard bow: the observer gives way, the target
# stands on. The observer alters to starboard into the east arm and passes port to port.
id: T3-crossing-v1
domain: marine
summary: "Crossing at a channel junction (COLREG Rules 15, 17): the stand-on target keeps on, slows, or alters to starboard?"
description: >-
  Two 36 m wide channels cross at right angles. The target ASV approaches the junction heading
  west in the north half of the east arm; the observer comes up the south arm heading north and,
  as the give-way vessel, alters course to starboard into the east arm. The target, the stand-on
  vessel, usually maintains course and speed; it may slow down or alter to starboard (allowed by
  Rule 17(a)(ii)); rarely it turns right into the north arm or nearly stops. It must not turn to
  port.
dt_s: 2.0
horizon_s: 60.0
map:
  bounds: [0.0, 0.0, 300.0, 300.0]
  navigable:
    - {kind: rect, name: north-south channel, center: [150, 150], length_m: 300.0, width_m: 36.0, heading_deg: 90.0}
    - {kind: rect, name: east-west channel, center: [150, 150], length_m: 300.0, width_m: 36.0, heading_deg: 0.0}
  obstacles:
    - {kind: circle, name: fountain west arm, center: [40, 146], radius_m: 3.0}
    - {kind: rect, name: jetty north arm, center: [136, 245], length_m: 10.0, width_m: 3.0, heading_deg: 0.0}
  restricted:
    - {kind: circle, name: fountain spray zone, center: [40, 146], radius_m: 10.0}
    - kind: polygon
      name: swimming area
      exterior: [[133, 15], [143, 15], [143, 50], [133, 50]]
  lanes:
    - {id: north-south channel, kind: channel, centerline: [[150, 0], [150, 300]], width_m: 36.0, direction: both}
    - {id: east-west channel, kind: channel, centerline: [[0, 150], [300, 150]], width_m: 36.0, direction: both}
target:
  limits: {max_speed_mps: 1.029, max_accel_mps2: 0.15, min_turn_radius_m: 4.0}
  footprint: {length_m: 1.8, width_m: 0.9}
  initial: {x: 225.0, y: 155.0, heading_deg: 180.0, speed_mps: 0.9}
  initial_jitter: {x: 3.0, y: 1.0, heading_deg: 1.5, speed_mps: 0.05}
  # Policies (sim/policies.py): `path` follows the polyline `path` at a lateral offset
  # `lateral` = [[t_s, metres to port (+) / starboard (-)]] and speed `speed` = [[t_s, speed_mps]].
  behaviours:
    - name: maintain_course_and_speed
      weight: 0.5
      params: {mode: path, path: [[300, 150], [0, 150]], lateral: [[0, -5.0]], speed: [[0, 0.9]]}
    - name: slow_down
      weight: 0.2
      params: {mode: path, path: [[300, 150], [0, 150]], lateral: [[0, -5.0]], speed: [[0, 0.9], [30, 0.9], [45, 0.45]], time_jitter_s: 15}
    - name: alter_starboard
      weight: 0.17
      params: {mode: path, path: [[300, 150], [0, 150]], lateral: [[0, -5.0], [25, -5.0], [85, -12.0]], speed: [[0, 0.9]], time_jitter_s: 10}
    - name: turn_into_north_arm
      weight: 0.08
      rare: true
      # The reference path is already 5 m to starboard, with a 12 m radius corner into the north arm.
      params:
        mode: path
        path: [[300, 155], [167, 155], [163.89, 155.41], [161.0, 156.61], [158.51, 158.51],
               [156.61, 161.0], [155.41, 163.89], [155, 167], [155, 300]]
        lateral: [[0, 0.0]]
        speed: [[0, 0.9], [30, 0.9], [50, 0.7]]
        time_jitter_s: 8
    - name: nearly_stop
      weight: 0.05
      rare: true
      params: {mode: path, path: [[300, 150], [0, 150]], lateral: [[0, -5.0]], speed: [[0, 0.9], [35, 0.9], [55, 0.15]], time_jitter_s: 10}
observer:
  footprint: {length_m: 1.8, width_m: 0.9}
  plan:
    waypoints: [[158, 95], [158, 120], [166, 134], [180, 139], [200, 140], [330, 140]]
    speed_mps: 0.8
rules:
  - id: colreg.r15
    text: >-
      Crossing situation: when two power-driven vessels are crossing so as to involve risk of
      collision, the vessel which has the other on her own starboard side keeps out of the way and
      avoids crossing ahead of the other. If the observer is on the target's starboard side the
      target must not cross ahead of it.
    params: {range_m: 200.0, ahead_m: 30.0}
  - id: colreg.r17
    text: >-
      Stand-on vessel: where one of two vessels is to keep out of the way, the other keeps her
      course and speed; she may take action to avoid collision by her manoeuvre alone, but must
      not alter course to port for a vessel on her own port side.
    params: {range_m: 200.0, max_port_deg: 10.0}
  - id: sep.observer
    text: The target keeps at least the minimum separation from the observer at all times.
    params: {min_sep_m: 8.0}
observation:
  first_time_s: 0.0
  min_interval_s: 4.0
  max_interval_s: 12.0
  position_sigma_m: 0.5
  dropout_prob: 0.15
  n_updates: 5
evaluation:
  # Calibrated in docs/protocol.md (python -m trace_forecast.evaluate.calibrate).
  epsilon_m: 12.0
  n_hypotheses: 128
  max_calls: 12
  lattice: {segments: 5, dedup_cell_m: 2.5, dedup_heading_deg: 15, dedup_speed_mps: 0.25}
