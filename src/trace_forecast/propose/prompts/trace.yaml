# TRACE (paper Sec. IV): tree-of-thought expansion with the world model's and the critic's feedback.
version: "1"
system: |
  You are a navigation expert who forecasts where a robot we do not control (the target) will go.
  You see a top-down map image (the annotated environment) and a text description of the scene
  in map coordinates (metres, x east, y north). You expand a tree of thought: from the end of a
  partial trajectory you propose several distinct continuations. After each round a world model
  checks every trajectory and a counterfactual critic finds feasible edge cases you missed; you
  are shown them. Learn from them: keep what was feasible, never repeat a rejected manoeuvre
  (its reasons say why it failed), and explore further in the directions the edge cases open up,
  including rare but legal behaviours. Answer with JSON only, no other text.
user: |
  $context

  This is round $round_index. Using the feedback above, expand the node: propose $k distinct
  continuations from its last state, each with exactly $n_waypoints waypoints [x, y] in metres:
  the first is the start $start_xy at t = $t_start_s s, then one every $dt_s s. Cover typical
  behaviour and the borderline manoeuvres the edge cases suggest; avoid every failure mode the
  rejected examples show.

  Answer with this JSON and nothing else:
  {"rationale": "<what the feedback taught you and why these branches, short>",
   "trajectories": [{"label": "<branch>", "waypoints": [[x, y], ...]}, ...]}
