"""The bench's outputs: results.csv, the paper-style tables (markdown) and the figures (PNG).

* ``results.csv``: one row per task, method, run, update (:data:`~.episode.COLUMNS`).
* ``table1_coverage.md``: coverage mean ± std over runs and updates per task × method, with
  oracle@N and coverage / oracle beside it (paper Table I).
* ``table2_invalid.md``: TRACE's invalid % per update M1..M5 × task (paper Table II), and the same
  for every generator method below it.
* ``fig3_generator_valid.png``: generator-only valid count per update, per method (paper Fig. 3).
* ``fig4_qualitative.png``: each method's hypotheses on T2 and T5 (paper Fig. 4), run 0, M2 (the
  first update at which TRACE's memory and observation pruning act; fixed before any results).
* ``table_coverage_vs_n.md`` and ``fig_coverage_vs_n.png``: coverage of Γ* by the first n outputs
  (n = 1, 2, 4, .., 128, capped at N; columns ``coverage_at_n``) per task × method, with oracle@n
  (``oracle_at_n``) beside it; linked from ``table1_coverage.md``.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from .episode import COLUMNS, CURVE_NS

# results.csv: the episode columns, then the stored run's variant (the hash of its identity, see
# bench/plan.py), so a row can be traced to the configuration that made it.
CSV_COLUMNS: tuple[str, ...] = (*COLUMNS, "variant")


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CSV_COLUMNS), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})


def _ms(vals: list[float]) -> tuple[float, float]:
    a = np.asarray([v for v in vals if v is not None and not math.isnan(v)], float)
    if a.size == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def _group(rows: list[dict[str, Any]], *keys: str) -> dict[tuple, list[dict[str, Any]]]:
    g: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        g[tuple(r[k] for k in keys)].append(r)
    return g


def _order(values: set, preferred: tuple[str, ...]) -> list:
    return [v for v in preferred if v in values] + sorted(v for v in values if v not in preferred)


def table1(rows: list[dict[str, Any]], methods: tuple[str, ...]) -> str:
    """Coverage mean ± std per task × method (over runs × updates); oracle@N and ratio beside it."""
    tasks = sorted({r["task"] for r in rows})
    ms = _order({r["method"] for r in rows}, methods)
    g = _group(rows, "task", "method")
    head = "| task | " + " | ".join(ms) + " | oracle@N |"
    lines = [head, "|" + "---|" * (len(ms) + 2)]
    for t in tasks:
        cells = []
        for m in ms:
            mean, std = _ms([r["coverage"] for r in g.get((t, m), [])])
            ratio, _ = _ms([r["coverage_over_oracle"] for r in g.get((t, m), [])])
            cells.append(f"{100 * mean:.1f} ± {100 * std:.1f} ({100 * ratio:.0f}%)")
        orc, _ = _ms([r["oracle_coverage"] for r in rows if r["task"] == t])
        lines.append(f"| {t} | " + " | ".join(cells) + f" | {100 * orc:.1f} |")
    lines.append("")
    lines.append(
        "Coverage of Γ* in % (mean ± std over runs and updates M1..M5); in brackets the "
        "mean of coverage / oracle@N per update."
    )
    return "\n".join(lines)


def table2(rows: list[dict[str, Any]], method: str) -> str:
    """Invalid % per update × task for one method (mean ± std over runs)."""
    rows = [r for r in rows if r["method"] == method]
    tasks = sorted({r["task"] for r in rows})
    ups = sorted({r["update"] for r in rows})
    g = _group(rows, "task", "update")
    lines = [
        f"**{method}**",
        "",
        "| update | " + " | ".join(tasks) + " |",
        "|" + "---|" * (len(tasks) + 1),
    ]
    for u in ups:
        cells = []
        for t in tasks:
            mean, std = _ms([r["invalid_fraction"] for r in g.get((t, u), [])])
            cells.append(f"{100 * mean:.1f} ± {100 * std:.1f}")
        lines.append(f"| M{u} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def fig3(rows: list[dict[str, Any]], methods: tuple[str, ...], path: Path) -> None:
    """Generator-only valid count per update (mean over runs), one panel per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gen = [r for r in rows if r["proposer"] != "none"]
    tasks = sorted({r["task"] for r in gen})
    if not tasks:
        return
    ms = _order({r["method"] for r in gen}, methods)
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3), squeeze=False)
    g = _group(gen, "task", "method", "update")
    for ax, t in zip(axes[0], tasks, strict=True):
        for m in ms:
            ups = sorted({u for (tt, mm, u) in g if tt == t and mm == m})
            if not ups:
                continue
            mean = [_ms([r["generator_valid"] for r in g[(t, m, u)]])[0] for u in ups]
            ax.plot(ups, mean, marker="o", label=m)
        ax.set_title(t)
        ax.set_xlabel("update")
        ax.set_xticks(sorted({r["update"] for r in gen}))
    _finish(fig, axes, "generator-only valid count", provenance(gen), "(mean over runs)", path)


def _finish(fig: Any, axes: Any, ylabel: str, head: str, what: str, path: Path) -> None:
    """A row of panels' common end: y label, legend, the provenance line as title, saved, closed."""
    import matplotlib.pyplot as plt

    axes[0][0].set_ylabel(ylabel)
    axes[0][-1].legend(fontsize=7)
    fig.suptitle(f"{head.replace('`', '')} {what}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig4(cfg: Any, path: Path, tasks: tuple[str, ...] | None = None, update: int = 2) -> bool:
    """Each method's hypotheses on T2 and T5 (run 0, update M2) rendered by viz; False if impossible.

    ``tasks``: the scenarios to show (default: T2 and T5 where ``cfg.tasks`` names them so)."""
    from ..sim.episode import UpdateIndex
    from .episode import episode_inputs, run_method
    from .toolkit import resolve_toolkit

    tk = resolve_toolkit(cfg.toolkit)
    if tk.render_scene is None:
        return False
    if tasks is None:
        tasks = tuple(t for t in ("T2", "T5") if t in cfg.tasks) or tuple(cfg.tasks[:1])
    if tk.render_grid is None:
        return False
    shown = UpdateIndex.from_number(update)
    groups = []
    for t in tasks:
        # One scenario, episode, world model and Γ* (up to the shown update) for every method.
        inputs = episode_inputs(t, 0, toolkit=tk, n_updates=shown.number)
        sc, ep, gt = inputs.scenario, inputs.episode, inputs.ground_truths[shown]
        groups.append([])
        for m in cfg.methods:
            run = run_method(inputs, m, vlm=cfg.vlm, base_url=cfg.base_url, keep=True)
            rec = run.records[shown]
            # Panels drawn on one grid at the paper's width (viz.render.render_grid), every
            # output with F's verdict, one legend for the map, Γ*, truth and verdicts.
            groups[-1].append(
                {
                    "scenario": sc,
                    "episode": ep,
                    "update_index": shown.zero_based,
                    "hypotheses": rec.result.hypotheses,
                    "verdicts": rec.result.feasible,
                    "ground_truth": gt.trajectories,
                    "show_truth": True,
                    "title": f"{sc.id.split('-')[0]} {shown.label} · {rec.row['method']} · "
                    f"cov. {100 * rec.row['coverage']:.0f}%",
                }
            )
    tk.render_grid(
        groups,
        title=f"Hypotheses at M{update}, run 0 (one seeded episode per task) · proposer "
        f"{cfg.vlm} for the generator methods, none for the model-based ones",
        out=path,
    )
    return True


def _curve_points(
    rows: list[dict[str, Any]], prefix: str, budget: int | None = None
) -> list[tuple[int, float, float]]:
    """(n, mean, std) of the ``{prefix}_at_n`` columns over rows, n capped at the budget N.

    Columns past N repeat the value at N (see episode.CURVE_NS); they are folded into one point at
    n = N, so a curve never shows a flat tail the method could not have reached. None: no cap.
    """
    out: list[tuple[int, float, float]] = []
    seen: set[int] = set()
    for n in CURVE_NS:
        k = n if budget is None else min(n, budget)
        if k in seen:
            continue
        mean, std = _ms([r.get(f"{prefix}_at_{n}") for r in rows])
        if math.isnan(mean):
            continue
        seen.add(k)
        out.append((k, mean, std))
    return out


def table_coverage_vs_n(
    rows: list[dict[str, Any]], methods: tuple[str, ...], budgets: dict[str, int] | None = None
) -> str:
    """Coverage (%) of the first n outputs, mean ± std over runs and updates; oracle@n last.

    ``budgets``: task → output budget N (caps n; None: the columns as they are).
    """
    budgets = budgets or {}
    rows = [r for r in rows if r.get(f"coverage_at_{CURVE_NS[0]}") is not None]
    if not rows:
        return "No coverage_at_n columns in these results (stored before the curve existed)."
    g = _group(rows, "task", "method")
    parts = []
    for t in sorted({r["task"] for r in rows}):
        trows = [r for r in rows if r["task"] == t]
        cap = budgets.get(t)
        ns = [k for k, _, _ in _curve_points(trows, "oracle", cap)]
        lines = [
            f"**{t}**",
            "",
            "| method | " + " | ".join(f"n={k}" for k in ns) + " |",
            "|" + "---|" * (len(ns) + 1),
        ]
        for m in _order({r["method"] for r in trows}, methods):
            pts = {k: (a, b) for k, a, b in _curve_points(g[(t, m)], "coverage", cap)}
            cells = [
                f"{100 * pts[k][0]:.1f} ± {100 * pts[k][1]:.1f}" if k in pts else "" for k in ns
            ]
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        # Γ* and the oracle are per (task, run, update): one copy each, not one per method.
        orc = list({(r["run"], r["update"]): r for r in trows}.values())
        opts = {k: a for k, a, _ in _curve_points(orc, "oracle", cap)}
        lines.append("| oracle@n | " + " | ".join(f"{100 * opts[k]:.1f}" for k in ns) + " |")
        parts.append("\n".join(lines))
    parts.append(
        "Coverage of Γ* in % by the first n feasible outputs of each method (the prefix order is "
        "in docs/strategies.md), mean ± std over runs and updates; n is capped at the output "
        "budget N, so the last column is Table I's coverage. oracle@n: greedy set cover of Γ* "
        "with n of its own members (mean over runs and updates)."
    )
    return "\n\n".join(parts)


def fig_coverage_vs_n(
    rows: list[dict[str, Any]],
    methods: tuple[str, ...],
    path: Path,
    budgets: dict[str, int] | None = None,
) -> bool:
    """Mean coverage vs n per method (log2 x axis), oracle@n dashed; one panel per task.

    False (nothing written) when no row has the curve columns.
    """
    budgets = budgets or {}
    rows = [r for r in rows if r.get(f"coverage_at_{CURVE_NS[0]}") is not None]
    tasks = sorted({r["task"] for r in rows})
    if not tasks:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = _order({r["method"] for r in rows}, methods)
    colours = {m: f"C{i % 10}" for i, m in enumerate(ms)}
    fig, axes = plt.subplots(
        1, len(tasks), figsize=(3.2 * len(tasks), 3.2), squeeze=False, sharey=True
    )
    g = _group(rows, "task", "method")
    for ax, t in zip(axes[0], tasks, strict=True):
        trows = [r for r in rows if r["task"] == t]
        for m in ms:
            pts = _curve_points(g.get((t, m), []), "coverage", budgets.get(t))
            if pts:
                ax.plot(
                    [k for k, _, _ in pts],
                    [100 * a for _, a, _ in pts],
                    marker="o",
                    ms=3,
                    color=colours[m],
                    label=m,
                )
        orc = list({(r["run"], r["update"]): r for r in trows}.values())
        pts = _curve_points(orc, "oracle", budgets.get(t))
        ax.plot(
            [k for k, _, _ in pts], [100 * a for _, a, _ in pts], "k--", lw=1.2, label="oracle@n"
        )
        ax.set_xscale("log", base=2)
        ax.set_xticks([k for k, _, _ in pts], [str(k) for k, _, _ in pts], fontsize=7)
        ax.set_ylim(0, 102)
        ax.set_title(t)
        ax.set_xlabel("n outputs")
        ax.grid(alpha=0.3)
    _finish(fig, axes, "coverage of Γ* [%]", provenance(rows), "(mean over runs, updates)", path)
    return True


def _budgets(plan: Any, tasks: set[str]) -> dict[str, int]:
    """Task → output budget N (``evaluation.n_hypotheses``), read from the scenarios."""
    from .toolkit import resolve_toolkit

    tk = resolve_toolkit(plan.toolkit)
    from ..scenario.commonroad import target_chosen_elsewhere

    with target_chosen_elsewhere():  # N does not depend on the target
        return {t: int(tk.make_scenario(plan.arg(t)).spec.evaluation.n_hypotheses) for t in tasks}


def _fig4_tasks(plan: Any) -> tuple[str, ...]:
    """Fig. 4's tasks: T2 and T5 where the bench has them (by canonical id), else its first."""
    keys = [t.key for t in plan.tasks]
    picked = tuple(k for k in keys if k.split("-")[0] in ("T2", "T5"))
    return tuple(plan.arg(k) for k in (picked or keys[:1]))


def provenance(rows: list[dict[str, Any]]) -> str:
    """The head line of every table: the proposer(s) and run counts read from the rows
    themselves, never from the command line that asked for them."""
    props = sorted({r["proposer"] for r in rows if r["proposer"] != "none"})
    who = ", ".join(f"`{p}`" for p in props) if props else "none (model-based methods only)"
    runs = _group(rows, "task", "method")
    counts = sorted({len({r["run"] for r in g}) for g in runs.values()})
    n = "/".join(map(str, counts)) or "0"
    return f"Proposer: {who} · seeded runs per task × method: {n}"


def write_report(cfg: Any, store: Any, plan: Any = None) -> dict[str, Path]:
    """Write every output of a bench from its store; returns name → path.

    Only the stored runs this bench asks for are read (``plan.keys``, see :mod:`.plan`; made
    from ``cfg`` if not given): runs of other proposers, run counts, critics or configurations
    in the same folder stay in the store and out of the tables.
    """
    from .plan import make_plan

    out = Path(cfg.out)
    plan = plan or make_plan(cfg)
    rows = store.rows(plan.keys)
    paths = {
        "csv": out / "results.csv",
        "table1": out / "table1_coverage.md",
        "table2": out / "table2_invalid.md",
    }
    write_csv(rows, paths["csv"])
    head = provenance(rows)
    budgets = _budgets(plan, {r["task"] for r in rows})
    paths["curve_table"] = out / "table_coverage_vs_n.md"
    paths["curve_table"].write_text(
        f"{head}\n\n" + table_coverage_vs_n(rows, cfg.methods, budgets) + "\n"
    )
    curve_fig = out / "fig_coverage_vs_n.png"
    if cfg.figures and fig_coverage_vs_n(rows, cfg.methods, curve_fig, budgets):
        paths["curve_fig"] = curve_fig
    links = "Coverage against the output size n: [table_coverage_vs_n.md](table_coverage_vs_n.md)"
    if "curve_fig" in paths:
        links += ", ![coverage vs n](fig_coverage_vs_n.png)"
    paths["table1"].write_text(f"{head}\n\n" + table1(rows, cfg.methods) + "\n\n" + links + "\n")
    gen_methods = [
        m
        for m in _order({r["method"] for r in rows}, cfg.methods)
        if any(r["method"] == m and r["proposer"] != "none" for r in rows)
    ]
    lead = [m for m in gen_methods if m.startswith("trace")] + [
        m for m in gen_methods if not m.startswith("trace")
    ]
    paths["claims"] = out / "claims.md"
    lead_m = "trace" if any(r["method"] == "trace" for r in rows) else "trace-nocritic"
    paths["claims"].write_text(f"{head}\n\n" + claims(rows, lead_m) + "\n")
    paths["table2"].write_text(
        f"{head}. Invalid % = share of everything the generator (and, for "
        "TRACE, the critic) produced in an update that the world model rejected.\n\n"
        + "\n\n".join(table2(rows, m) for m in lead)
        + "\n"
    )
    if cfg.figures:
        paths["fig3"] = out / "fig3_generator_valid.png"
        fig3(rows, cfg.methods, paths["fig3"])
        p4 = out / "fig4_qualitative.png"
        if fig4(cfg, p4, tasks=_fig4_tasks(plan)):
            paths["fig4"] = p4
    return paths


def claims(rows: list[dict[str, Any]], lead: str = "trace") -> str:
    """The paper's claims checked on these rows, as plain statements (true or false, with numbers).

    * the lead method's coverage above ToT, GIoT and CoT on every task;
    * its coverage ≥ 0.9 of oracle@N (mean of the per-update ratios);
    * its invalid fraction falling M1 → M5 and its generator-only valid count rising (means over
      runs, first vs last update).
    """
    tasks = sorted({r["task"] for r in rows})
    g = _group(rows, "task", "method")
    out = []
    for t in tasks:
        lead_cov = _ms([r["coverage"] for r in g.get((t, lead), [])])[0]
        if math.isnan(lead_cov):
            continue
        others = {
            m: _ms([r["coverage"] for r in g.get((t, m), [])])[0]
            for m in ("tot", "giot", "cot")
            if (t, m) in g
        }
        beats = all(lead_cov > v for v in others.values())
        ratio = _ms([r["coverage_over_oracle"] for r in g[(t, lead)]])[0]
        by_u = _group(g[(t, lead)], "update")
        ups = sorted(u for (u,) in by_u)
        inv = [_ms([r["invalid_fraction"] for r in by_u[(u,)]])[0] for u in ups]
        gv = [_ms([r["generator_valid"] for r in by_u[(u,)]])[0] for u in ups]
        vs = ", ".join(f"{m} {100 * v:.1f}%" for m, v in others.items())
        out.append(
            f"- {t}: {lead} {100 * lead_cov:.1f}% vs {vs} → "
            f"{'above all' if beats else 'NOT above all'}; coverage/oracle {ratio:.2f} "
            f"({'≥' if ratio >= 0.9 else '<'} 0.9); invalid M{ups[0]}→M{ups[-1]} "
            f"{100 * inv[0]:.1f}% → {100 * inv[-1]:.1f}% "
            f"({'falling' if inv[-1] < inv[0] else 'not falling'}); generator-only valid "
            f"{gv[0]:.1f} → {gv[-1]:.1f} ({'rising' if gv[-1] > gv[0] else 'not rising'})"
        )
    return "\n".join(out)
