# A user scenario: the map layers come from a GeoJSON file (pond-layers.geojson, next to this file),
# the agents, rules and evaluation settings from here. Load it with
#   trace-forecast show examples/pond-overtaking.yaml --json
#   trace-forecast render examples/pond-overtaking.yaml -o pond.png
# Coordinates [m], x east, y north; headings in degrees counter-clockwise from +x.
id: pond-overtaking
domain: marine
summary: "A slow ASV crossing a pond is overtaken by the observer; it may yield or slow down."
dt_s: 2.0
horizon_s: 60.0
map:
  bounds: [0.0, 0.0, 200.0, 135.0]
  geojson: pond-layers.geojson   # features carry properties.layer: navigable | obstacles | restricted
  obstacles:
    - {kind: circle, name: fountain, center: [150, 70], radius_m: 2.0}
  restricted:
    - {kind: circle, name: spray zone, center: [150, 70], radius_m: 8.0}
  lanes: []
target:
  limits: {max_speed_mps: 1.029, max_accel_mps2: 0.15, min_turn_radius_m: 4.0}
  footprint: {length_m: 1.8, width_m: 0.9}
  initial: {x: 40.0, y: 55.0, heading_deg: 0.0, speed_mps: 0.5}
  initial_jitter: {x: 2.0, y: 1.0, heading_deg: 2.0, speed_mps: 0.05}
  behaviours:
    - name: keep_course
      weight: 0.6
      params: {mode: heading, heading: [[0, 0]], speed: [[0, 0.5]]}
    - name: yield_starboard
      weight: 0.3
      params: {mode: heading, heading: [[0, 0], [20, 0], [24, 20], [50, 20], [54, 0]], speed: [[0, 0.5]], time_jitter_s: 8}
    - name: slow_down
      weight: 0.1
      rare: true
      params: {mode: heading, heading: [[0, 0]], speed: [[0, 0.5], [20, 0.5], [35, 0.25]], time_jitter_s: 8}
observer:
  footprint: {length_m: 1.8, width_m: 0.9}
  plan:
    waypoints: [[15, 58], [40, 64], [150, 64], [190, 64]]
    speed_mps: 0.95
rules:
  - id: sep.observer
    text: The target keeps at least the minimum separation from the observer at all times.
    params: {min_sep_m: 5.0}
observation:
  min_interval_s: 4.0
  max_interval_s: 12.0
  position_sigma_m: 0.5
  dropout_prob: 0.15
  n_updates: 5
evaluation:
  epsilon_m: 3.0
