# The offline proposer's prior, version 1: every number that shapes its proposals, named.
# Loaded with yaml.safe_load and validated by offline/prior.py (an unknown or missing key is an
# error). These are the numbers published results were made with (docs/results.md): changing one
# changes the offline proposer's output, so a change is a new version (prior-v2.yaml), not an edit.
# Units are in the names (_m metres, _s seconds, _mps m/s, _mps2 m/s², _deg degrees); "fraction"
# is of the nominal path length unless stated; ranges are [low, high] of a uniform draw.
version: "1"

pool:
  size: 320 # prior candidates drawn per call; the k answers are sampled from them
  per_k: 16 # ... at least this many per asked trajectory (sampling k stays close to the prior)
  giot_temperature_per_round: 0.05 # GIoT flattens the family prior by this per round ...
  giot_max_rounds: 10 # ... for at most this many rounds

path_scale: # the nominal path length the kernels and jitter scale with [m]
  min_speed_fraction: 0.3 # speed used: max(v0, this x max speed)
  min_body_lengths: 2.0 # and at least this many body lengths

feedback: # kernel-weighted update from the memory (adaptation.py)
  kernel_fraction: 0.15 # kernel bandwidth, fraction of the path scale
  reject_strength: 0.9 # a candidate on top of a rejected example keeps 10 % of its weight
  feasible_gain: 2.0 # ... on top of a feasible example gets x3
  edge_gain: 3.0 # ... on top of an edge case gets x4
  duplicate_fraction: 0.03 # closer than this (x path scale) counts as the same proposal
  duplicate_damping: 0.5 # weight taken off a near-copy of a good example
  transfer_reasons: ["kin.", "colreg.", "road."] # lessons about shape: compared in start frames
  checkpoints: 4 # the kernels compare positions at this many checkpoints

selection:
  repulsion: 0.5 # weight taken off a pick's near-duplicates (x kernel), per pick
  bandwidth_duplicates: 0.5 # repulsion bandwidth, x duplicate_fraction x path scale

family_posterior: # Beta posterior of each family's acceptance (adaptation._family_factor)
  bandwidth_scale: 2.0 # responsibilities from a kernel this many times wider
  prior_accept: 2.0 # Beta a0: a family is assumed mostly fine until shown otherwise
  prior_reject: 1.0 # Beta b0

tempering: # reason codes in memory temper the prior (adaptation._tempering)
  p_sloppy: 0.25 # share of candidates with believed limits looser than the true ones ...
  p_sloppy_decay: 0.6 # ... x this per kin.* rejection
  slop_extra: 1.5 # believed-limit factor up to 1 + this ...
  slop_decay: 0.7 # ... x this per kin.* rejection
  lookahead_extra: 0.6 # pure-pursuit lookahead factor up to 1 + this ...
  lookahead_decay: 0.8 # ... x this per map.* rejection
  offset_decay: 0.85 # lateral offsets x this per lateral rejection
  port_decay: 0.5 # port alterations / shifts x this per "do not turn to port" rejection
  left_decay: 0.6 # shifts to port x this per "keep right" rejection
  lateral_reasons: ["colreg.r9", "road.wrong_way", "road.oncoming_lane", "map.offroad"]
  port_reasons: ["colreg.r14", "colreg.r17"]
  left_reasons: ["colreg.r9", "road.wrong_way", "road.oncoming_lane"]
  respect_limits_below: 0.2 # the rationale says "kept within limits" when p_sloppy is below

imitation: # replaying feasible examples' and edge cases' controls (adaptation._imitations)
  feasible_weight: 1.0
  edge_weight: 2.0
  max_share: 0.6 # imitation's share of the pool mass tends to this ...
  half_share_mass: 4.0 # ... and is half of it at this much example weight
  copies: 4 # jittered copies per example, the first exact in distribution
  open_water_room_m: 10.0 # lateral room where there is no lane
  lat_fraction: 0.02 # copies end ~ this x path + lat_base_m apart sideways ...
  lat_base_m: 0.3
  lat_room_fraction: 0.3 # ... at most this x the room (at least min_room_m)
  min_room_m: 0.2
  lon_fraction: 0.03 # ... and ~ this x path + lon_base_m apart along it
  lon_base_m: 0.3

scene: # reading routes from the map (scene.py, routes.py)
  reach_speed_fraction: 0.5 # routes are searched to max(v0, this x max speed) x duration ...
  reach_factor: 1.2 # ... x this ...
  reach_extra_m: 5.0 # ... + this [m]
  extend_factor: 2.0 # routes are extended straight by max speed x duration x this ...
  extend_extra_m: 20.0 # ... + this [m]
  lane_buffer_widths: 0.5 # the target is "in" a lane within this x its width of the polygon
  probe_m: 0.5 # a lane's direction at a point: its chord over +- this [m]
  join_m: 1.0 # a lane starting this close to where another ends continues it [m] ...
  join_deg: 60.0 # ... if its first direction is within this angle of the other's last one
  max_chains: 6 # continuations kept per request (the straightest first)
  chain_search_factor: 4 # stop growing continuations after this x max_chains
  parallel_deg: 12.0 # a fork or branch turning less than this is near-parallel (a lane change)
  u_turn_deg: 150.0 # a branch turning more than this is a U-turn (not proposed)
  min_branch_tail_m: 5.0 # a branch whose lane ends within this of the junction is not one
  branch_probe_reach: 0.5 # a branch's direction over this x the reach
  junction_probe_m: 1.0 # the main route's direction at a junction: chord over +- this [m]
  default_lane_width_m: 3.5 # a fork into a lane without a width
  smooth_corner_deg: 30.0 # a route whose sharpest vertex turn is below this is a smooth lane

encounter: # the offline proposer's own COLREG reading (encounter.py; docs/offline.md)
  head_on_bearing_deg: 20.0 # head-on: the observer within this of the target's bow ...
  reciprocal_deg: 20.0 # ... on a course within this of the reciprocal
  give_way_bearing_deg: 112.5 # give way: the observer on the starboard side forward of this

speed_scale: # a recorded road vehicle's speed changes (scene.speed_scale)
  comfort_accel_mps2: 2.0 # a typical firm but comfortable acceleration of a car [m/s²]
  largest_speed_up: 0.6 # the prior's largest speed-up, fraction of the scale
  min_mps: 0.5

families: # prior weight of each family (sampling.family_weights)
  base:
    keep: 4.0
    slow: 1.2
    speed_up: 0.5
    stop: 0.3
    shift_starboard: 1.0
    shift_port: 0.5
    alter_starboard: 0.8
    alter_port: 0.4
    branch: 1.5 # where a route turns off; 0 otherwise
  road: # a road vehicle veers less and stops more
    alter_starboard: 0.3
    alter_port: 0.15
    shift_port: 0.3
    stop: 0.4
  open_water_alter_starboard: 1.2 # marine, no channel: course alterations are natural
  head_on: # Rule 14 (head-on): alter to starboard
    alter_starboard: 2.5
    shift_starboard: 1.0
    alter_starboard_again: 1.0 # ... so that it, not "keep", is the single most typical answer
  channel_shift_starboard: 1.5 # Rule 9 / 13 in a channel: keep to starboard
  give_way: # Rule 15: slow or pass astern
    slow: 1.5
    alter_starboard: 1.0
  stand_on_keep: 2.0 # Rule 17 stand-on: maintain course and speed
  right_turn_setup_branch: 4.0 # set up for a right turn: the turn becomes the typical answer
  right_setup_offset_widths: 0.2 # set up: right of the centre by this x lane half width ...
  right_setup_angle_deg: 1.5 # ... or nose angled right by this

sampling: # drawing manoeuvre parameters (sampling.sample_prior)
  open_water_room_m: 8.0 # lateral room of a boat without a lane ...
  road_room_m: 3.5 # ... and of a car
  min_room_m: 0.3
  p_course_stand_on: 0.75 # in a channel, hold the course line (stand-on) ...
  p_course: 0.3 # ... or otherwise
  course_heading_sigma_rad: 0.15 # ... less so when the heading is this uncertain (1/(1+(s/this)²))
  starboard_branch_weight: 1.0 # starboard / right turns are the common branch
  port_branch_weight: 0.6
  sharp_branch_weight: 0.3 # a branch with a sharp corner (a turn across a box)
  offset_sigma_room: 0.15 # lateral offset noise, x room
  dv_sigma_scale: 0.04 # speed noise, x speed scale
  t_on: [0.0, 0.4] # onset, fraction of the segment
  ramp: [0.2, 0.7] # duration of the change, fraction of the segment
  slow: [0.2, 0.7] # x min(v0, speed scale)
  stop: [0.85, 1.0] # x v0
  speed_up: [0.1, 0.6] # x speed scale
  shift_starboard: [0.3, 1.0] # x room
  shift_port: [0.3, 1.3] # x room
  alter_min_deg: 10.0
  alter_max_open_water_deg: 90.0 # boats in open water swing wide ...
  alter_max_channel_deg: 45.0 # ... in a channel less ...
  alter_max_road_deg: 35.0 # ... a car veers a little
  branch_slow: [0.1, 0.6] # a car slows for a turn, x v0
  branch_offset: [0.3, 1.0] # through a turn keep the side of the lane, x start offset
  alter_ramp: [0.1, 0.5]
  lookahead_min: 0.4 # pure-pursuit lookahead factor from this to the tempered max
  slop_min: 1.3 # a sloppy candidate's believed-limit factor from this
  sloppy_dv: [0.0, 0.25] # a sloppy candidate hurries: + this x v0 x (slop - 1)
  speed_sigma_clip: 2.0 # recorded targets: start speed re-estimated, clipped at this many sigma

nominal: # the single most typical member of each family (CoT)
  open_water_room_m: 8.0
  road_room_m: 3.5
  shift_room: 0.5
  slow: 0.4 # x v0
  speed_up: 0.2 # x v0
  alter_deg: 30.0
  t_on: 0.1
  ramp: 0.5

pursuit: # the closed-loop integrator (pursuit.simulate)
  lookahead_turn_radii: 2.0 # nominal lookahead at least this many minimum turn radii ...
  lookahead_speed_s: 1.2 # ... or this x max(v0, min_speed_fraction x max speed) [s]
  min_speed_fraction: 0.3
  believed_speed_slop: 0.5 # a sloppy candidate's believed max speed: x (1 + this x (slop - 1))
