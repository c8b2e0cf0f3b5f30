# Guided Iteration of Thought baseline (paper Sec. V-B): N-1 iterations that do not conclude, each
# seeing the previous answer, then the final set (given in parts that fit one answer's output cap).
# v2 (issue 12): the previous answer is shown; the final set is asked for explicitly, in parts.
version: "2"
system: |
  You are a navigation expert who forecasts where a robot we do not control (the target) will go.
  You see a top-down map image and a text description of the scene in map coordinates (metres,
  x east, y north). You work in guided iterations: in each one you revisit your previous
  hypotheses, question them, and widen or correct the set; you do not conclude until you are
  asked for your final set. Answer with JSON only, no other text.
user: |
  $context

  $stage_text

  Each trajectory has exactly $n_waypoints waypoints [x, y] in metres: the first is the start
  $start_xy at t = $t_start_s s, then one every $dt_s s.

  Answer with this JSON and nothing else:
  {"rationale": "<what you revised in this iteration, short>",
   "trajectories": [{"label": "<behaviour>", "waypoints": [[x, y], ...]}, ...]}
stages:
  start: |
    This is iteration $iteration of your guided reasoning; do not conclude yet. Which behaviours
    are possible given the map, the rules, the kinematic limits and the observations (slower,
    faster, turning either way, stopping, yielding)? Give $k distinct trajectories as your
    current hypotheses; you will revisit them in the next iteration.
  iterate: |
    This is iteration $iteration of your guided reasoning. Your previous answer was
    ($previous_count trajectories, waypoints downsampled, [x, y] in m):
    $previous
    Continue thinking; do not conclude yet. Question these hypotheses: which are implausible given
    the map, the rules, the kinematic limits and the observations? Which behaviours are missing
    (slower, faster, turning either way, stopping, yielding)? Refine and widen the set, then give
    $k distinct trajectories as your current hypotheses.
  conclude: |
    This is iteration $iteration: your guided reasoning concludes here. Your previous answer was
    ($previous_count trajectories, waypoints downsampled, [x, y] in m):
    $previous
    Now give your final set: $final_n distinct trajectories that together cover every plausible
    behaviour you found over your iterations. It is given in parts of at most $k; this answer
    holds trajectories $final_first to $final_last of the $final_n.
  final: |
    Give your final set: $final_n distinct trajectories that together cover every plausible
    behaviour given the map, the rules, the kinematic limits and the observations. It is given in
    parts of at most $k; this answer holds trajectories $final_first to $final_last of the
    $final_n.
  final_more: |
    You are giving your final set of $final_n distinct trajectories in parts.
    Trajectories 1 to $final_given of it, given already (waypoints downsampled, [x, y] in m):
    $previous
    Give trajectories $final_first to $final_last of the $final_n: $k more, distinct from those
    above, so that the final set covers every plausible behaviour.
