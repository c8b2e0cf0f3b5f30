"""Acceptance check (issue 10): does Γ* obey COLREG where the true situation calls for a rule?

    python benchmarks/check_colreg_gt.py [--seeds 10] [--no-cache]

The true situation at each update (target's true state and observer's state at the update time) is
classified by an independent classifier written here (atan2 bearings in degrees; not the world
model's kernel): head-on (each within 6° of the other's bow), overtaking / overtaken (more than
22.5° abaft the other's beam), crossing (the rest; the target stands on with the observer on its
port side). Risk of collision: closing, straight-line closest approach <= 25 m within 1.5 x the
horizon.

* T1: wherever the true state is head-on with risk of collision, the share of Γ* members whose net
  heading change to port exceeds 5° at some waypoint before their closest approach (the member's
  waypoint nearest the observer). Acceptance: <= 1 %.
* T2, T3: the independent class of every true state, the world model's class of the same state
  (``WorldModel.encounters``) and of every Γ* root; acceptance: T2 overtaking (the observer
  overtakes: the target is overtaken), T3 crossing with the target standing on.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import collections
import math

import numpy as np

from trace_forecast.evaluate.groundtruth import default_world, ground_truth
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode
from trace_forecast.world.rules import applied_rules

SECTOR_DEG, ABAFT_DEG, CPA_M, LOOKAHEAD_HORIZONS, PORT_DEG = 6.0, 112.5, 25.0, 1.5, 5.0


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def classify(
    target: np.ndarray, observer: np.ndarray, horizon_s: float, sector_deg: float = SECTOR_DEG
) -> tuple[str, bool]:
    """(class, risk of collision) of a target state against an observer state, both
    [x m, y m, heading rad, speed m/s]. Classes as the world model names them."""
    dx, dy = observer[0] - target[0], observer[1] - target[1]
    b_t = _wrap_deg(math.degrees(math.atan2(dy, dx) - target[2]))
    b_o = _wrap_deg(math.degrees(math.atan2(-dy, -dx) - observer[2]))
    if abs(b_t) <= sector_deg and abs(b_o) <= sector_deg:
        cls = "head_on"
    elif abs(b_o) > ABAFT_DEG and abs(b_t) < ABAFT_DEG:
        cls = "overtaking"
    elif abs(b_t) > ABAFT_DEG:
        cls = "overtaken"
    else:
        cls = "crossing_stand_on" if b_t > 0 else "crossing_give_way"
    vt = target[3] * np.array([math.cos(target[2]), math.sin(target[2])])
    vo = observer[3] * np.array([math.cos(observer[2]), math.sin(observer[2])])
    d, vr = np.array([dx, dy]), vo - vt
    closing = float(d @ vr) < 0.0
    t_cpa = min(-float(d @ vr) / max(float(vr @ vr), 1e-12), LOOKAHEAD_HORIZONS * horizon_s)
    risk = closing and float(np.linalg.norm(d + vr * max(t_cpa, 0.0))) <= CPA_M
    return cls, risk


def port_turn_share(members: np.ndarray, observer: np.ndarray) -> float:
    """Share of members ``(N, T, 4)`` turning more than PORT_DEG to port before their CPA."""
    dist = np.hypot(*(members[..., :2] - observer[None, :, :2]).transpose(2, 0, 1))
    k_cpa = dist.argmin(axis=1)
    dh = np.degrees((np.diff(members[..., 2], axis=1) + np.pi) % (2 * np.pi) - np.pi)
    cum = np.concatenate([np.zeros((len(members), 1)), np.cumsum(dh, axis=1)], axis=1)
    before = np.arange(members.shape[1])[None] <= k_cpa[:, None]
    return float(((cum > PORT_DEG) & before).any(axis=1).mean()) if len(members) else 0.0


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--no-cache", action="store_true", help="enumerate Γ* afresh (no cache)")
    a = p.parse_args()
    expected = {"T2": {"overtaken"}, "T3": {"crossing_stand_on"}}
    t1_members = t1_port = 0
    t1_worst = 0.0
    for task in ("T1", "T2", "T3"):
        sc = make_scenario(task)
        wm = default_world(sc)
        horizon = float(sc.spec.horizon_s)
        indep, world, roots = collections.Counter(), collections.Counter(), collections.Counter()
        agree = agree_doubt = n = 0
        r14 = applied_rules(sc)["colreg.r14"]
        doubt_sector = r14["head_on_sector_deg"] + r14["doubt_deg"]
        risky = collections.Counter()
        print(f"\n{task}: update  class (independent / world model)  risk  |Γ*|  port-turn share")
        for seed in range(a.seeds):
            ep = make_episode(sc, seed)
            for u in range(ep.n_updates):
                tf, of = ep.true_future(u), ep.observer_future(u)
                t0 = float(ep.times_s[ep.update_step(u)])
                cls, risk = classify(tf[0], of[0], horizon)
                wcls = wm.encounters(tf[None], t0_s=t0)[0]
                indep[cls] += 1
                world[wcls] += 1
                n += 1
                agree += cls == wcls or (not risk and wcls == "none")
                dcls, _ = classify(tf[0], of[0], horizon, doubt_sector)
                agree_doubt += dcls == wcls or (not risk and wcls == "none")
                if risk:
                    risky[cls] += 1
                row = f"  s{seed} M{u + 1}  {cls:>18} / {wcls:<18} {risk!s:>5}"
                if task == "T1" and not (cls == "head_on" and risk):
                    print(row)
                    continue
                gt = ground_truth(sc, ep.estimate(u), use_cache=not a.no_cache)
                obs = ep.observer_future(u)
                for c in wm.encounters(gt.roots[:, None, :].repeat(2, axis=1), t0_s=t0):
                    roots[c] += 1
                share = port_turn_share(gt.trajectories, obs)
                if task == "T1":
                    t1_members += len(gt.trajectories)
                    t1_port += round(share * len(gt.trajectories))
                    t1_worst = max(t1_worst, share)
                print(f"{row} {len(gt.trajectories):>7} {100 * share:8.2f} %")
        print(f"  true states, independent classifier: {dict(indep)}")
        print(f"  true states, world model:            {dict(world)}")
        print(f"  agreement (risk-free states may be 'none'): {agree}/{n}")
        print(
            f"  agreement with the independent classifier given the task's Rule 14(c) doubt"
            f" (head-on sector {doubt_sector:g}°): {agree_doubt}/{n}"
        )
        if roots:
            print(f"  Γ* roots, world model:               {dict(roots)}")
        if task in expected:
            ok = set(risky) <= expected[task]
            print(f"  states with risk of collision, independent classes: {dict(risky)}")
            print(f"  ... all within {sorted(expected[task])}: {'PASS' if ok else 'FAIL'}")
    if t1_members:
        share = t1_port / t1_members
        print(
            f"\nT1 head-on with risk: {t1_port}/{t1_members} Γ* members turn > {PORT_DEG:g}° to"
            f" port before their CPA = {100 * share:.3f} % (worst update {100 * t1_worst:.2f} %;"
            f" acceptance <= 1 %: {'PASS' if share <= 0.01 else 'FAIL'})"
        )


if __name__ == "__main__":
    main()
