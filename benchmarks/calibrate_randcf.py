"""The size rule of ``trace-randcf``, measured (docs/critic.md, *The trace-randcf ablation*).

Per task: the shipped critic's mean displacement |δ| = max_t ‖Ξ*(t) − Ξ(t)‖ over all its samples
(before F) on the validation split's parents (built-in geometry, episode seeds VAL_SEED + e, updates
M1, M3, M5, 16 offline parents each), and the latent σ at which the random perturbation of
``critic/randcf.py`` has the same mean |δ| on the same parents. The σ go into
``critic.randcf.SIGMA_BY_FAMILY``.

    python benchmarks/calibrate_randcf.py [--episodes 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--tasks", default="T1,T2,T3,T4,T5")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from trace_forecast.critic import load_critic
    from trace_forecast.critic.randcf import calibrate_sigma

    res = calibrate_sigma(load_critic(), tuple(a.tasks.split(",")), a.episodes)
    if a.json:
        print(json.dumps(res, indent=2))
        return
    print("task  critic mean |δ| m  σ  random mean |δ| m at σ")
    for t, r in res.items():
        print(
            f"{t}  {r['critic_mean_delta_m']:.2f}  {r['sigma']:.4f}  {r['random_mean_delta_m']:.2f}"
        )


if __name__ == "__main__":
    main()
