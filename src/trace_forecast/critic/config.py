"""The critic's typed configuration and its checked checkpoint format.

A shipped or trained critic is two files side by side: ``critic.pt`` (a plain ``state_dict`` of
tensors, loaded with ``torch.load(weights_only=True)``) and ``critic.json`` (this config plus the
sha256 of the weights file). Loading refuses a weights file whose hash or tensor shapes do not match
its config, so a tampered or mismatched checkpoint fails loudly instead of forecasting garbage.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from ..errors import CheckpointError

WEIGHTS_NAME = "critic.pt"
CONFIG_NAME = "critic.json"
FORMAT_VERSION = 1

# Rule ids the constraint embedding knows, plus a per-domain token. Not derived from schema.RuleId:
# the order is frozen by the trained embedding table (append, never reorder); a test checks that
# every schema rule id is here.
RULE_VOCAB: tuple[str, ...] = (
    "<marine>",
    "<road>",
    "colreg.r9",
    "colreg.r13",
    "colreg.r14",
    "colreg.r15",
    "colreg.r17",
    "road.wrong_way",
    "road.oncoming_lane",
    "sep.observer",
)


@dataclass(frozen=True)
class CriticConfig:
    """Architecture and loss settings of the counterfactual critic N_φ.

    Attributes:
        k_heads: counterfactuals per parent (K output heads).
        d_model: token width.
        n_heads: attention heads.
        n_layers: (self-attention + cross-attention) blocks over the trajectory tokens.
        n_steps: control steps per trajectory (T - 1); every built-in task has 30.
        traj_patch: waypoints per trajectory token (fewer tokens: the CPU latency target).
        n_basis: knots of each head's piecewise-linear control-offset profile.
        raster_px: local raster side [cells]; the raster spans ``raster_span`` reach lengths.
        patch_px: side of one map patch token [cells].
        raster_span: local raster half-width in units of the reach L = max_speed · horizon.
        constraint_encoder: ``rule_ids`` (learned embeddings) or ``minilm`` (sentence encoder).
        alpha: weight of L_feas; beta: weight of L_div.
        div_margin_eps: distance from the parent rewarded up to this many ε.
        head_div_weight: weight of the among-heads diversity term inside L_div.
        fit_weight: weight of the fit to verified alternatives (:mod:`.targets`); 0 turns it off.
        noise_dim: width of the per-head latent noise input (0: none, the heads are deterministic
            functions of the parent). With it the fit term is an implicit-MLE set loss: similar
            parents get different draws, so their counterfactuals do not coincide.
        batch_div_weight: weight of the across-the-batch spread inside L_div (:func:`.loss.batch_spread`).
        group_batch_frac: fraction of training batches drawn from one update's parents (similar
            parents, as the TRACE loop and the evaluation send them).
        road_margin_frac: surrogate clearance on road tasks, as a fraction of the footprint width
            (marine tasks keep 0.1).
        noise_only_heads: the K outputs are K draws of the noise branch alone, exchangeable (no
            fixed per-head part): a head index means nothing, so similar parents given different
            draws do not land on the same K manoeuvres (needs ``noise_dim > 0``).
        fit_match: pair verified targets and heads one to one in the fit term (see
            :func:`.targets.fit_loss`) instead of pulling each target's nearest head.
        fit_targets: where the fit term's targets come from: ``perturbations`` (random control
            perturbations filtered by the exact world model, :func:`.targets.alternative_targets`)
            or ``lattice`` (members of the training variant's own Γ*, issue 12's "coverage of
            training-time Γ* lattices", :func:`.targets.lattice_targets`; training only).
        hinge_linear: weight of a linear part added to L_feas's squared hinges. The squared hinge
            has no gradient at the limit, so small violations (the critic's usual ones: half a
            metre too close to the observer) cost almost nothing against L_div.
    """

    k_heads: int = 8
    d_model: int = 48
    n_heads: int = 4
    n_layers: int = 2
    n_steps: int = 30
    traj_patch: int = 3
    n_basis: int = 6
    raster_px: int = 24
    patch_px: int = 4
    raster_span: float = 0.75
    constraint_encoder: str = "rule_ids"
    alpha: float = 1.0
    beta: float = 0.1
    div_margin_eps: float = 5.0
    head_div_weight: float = 1.0
    fit_weight: float = 1.0
    noise_dim: int = 0
    batch_div_weight: float = 0.0
    group_batch_frac: float = 0.0
    road_margin_frac: float = 0.1
    hinge_linear: float = 0.0
    noise_only_heads: bool = False
    fit_match: bool = False
    fit_targets: str = "perturbations"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.raster_px % self.patch_px:
            raise ValueError(
                f"raster_px ({self.raster_px}) must be a multiple of patch_px ({self.patch_px})"
            )
        if self.d_model % self.n_heads:
            raise ValueError(
                f"d_model ({self.d_model}) must be a multiple of n_heads ({self.n_heads})"
            )
        if self.noise_only_heads and self.noise_dim <= 0:
            raise ValueError("noise_only_heads needs noise_dim > 0")
        if self.fit_targets not in ("perturbations", "lattice"):
            raise ValueError(
                f"fit_targets must be 'perturbations' or 'lattice', got {self.fit_targets!r}"
            )
        if self.constraint_encoder not in ("rule_ids", "minilm"):
            raise ValueError("constraint_encoder must be 'rule_ids' or 'minilm'")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CriticConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise CheckpointError(
                f"critic config has unknown fields {sorted(unknown)}; known: {sorted(known)}"
            )
        return cls(**d)


# The shipped critic's recipe (docs/critic.md): what `trace-forecast critic train` and
# `train_critic()` use by default. CriticConfig's own defaults stay those of the earliest
# checkpoints, because a config without a newer field must load as it was trained.
RECIPE: dict[str, Any] = {
    "noise_dim": 8,
    "road_margin_frac": 0.25,
    "hinge_linear": 1.0,
    "constraint_encoder": "minilm",
}


def recipe(**overrides: Any) -> CriticConfig:
    """The shipped critic's configuration, with ``overrides``."""
    return CriticConfig(**{**RECIPE, **overrides})


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_checkpoint_config(
    out_dir: Path,
    cfg: CriticConfig,
    weights: Path,
    training: dict[str, Any] | None = None,
    text_table: Path | None = None,
) -> Path:
    """Write ``critic.json`` next to ``weights``: the config, the sha256 of the weights (and of the
    rule-text table of a ``minilm`` critic) and provenance."""
    doc: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "config": asdict(cfg),
        "weights_file": weights.name,
        "weights_sha256": sha256_file(weights),
    }
    if text_table is not None:
        doc["text_table_file"] = text_table.name
        doc["text_table_sha256"] = sha256_file(text_table)
    doc["training"] = training or {}
    p = Path(out_dir) / CONFIG_NAME
    p.write_text(json.dumps(doc, indent=2))
    return p


def read_checkpoint_config(ckpt_dir: Path) -> tuple[CriticConfig, Path, dict[str, Any]]:
    """Read and check ``critic.json``; return (config, weights path, full document).

    Raises:
        CheckpointError: missing file, wrong format, or weights whose sha256 differs from the config.
    """
    ckpt_dir = Path(ckpt_dir)
    cpath = ckpt_dir / CONFIG_NAME
    if not cpath.is_file():
        raise CheckpointError(
            f"no critic config {cpath}; a checkpoint directory holds {CONFIG_NAME} and {WEIGHTS_NAME} "
            "(train one with `trace-forecast critic train --out DIR`)"
        )
    try:
        doc = json.loads(cpath.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{cpath} is not valid JSON: {e}") from e
    if doc.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{cpath}: format_version {doc.get('format_version')!r}, expected {FORMAT_VERSION}; retrain"
        )
    cfg = CriticConfig.from_dict(doc.get("config", {}))
    wpath = ckpt_dir / doc.get("weights_file", WEIGHTS_NAME)
    if not wpath.is_file():
        raise CheckpointError(f"weights file {wpath} named by {cpath} is missing")
    actual = sha256_file(wpath)
    if actual != doc.get("weights_sha256"):
        raise CheckpointError(
            f"weights {wpath} do not match their config {cpath}: sha256 {actual[:12]}… != "
            f"{str(doc.get('weights_sha256'))[:12]}…; the file was modified or belongs to another "
            "checkpoint. Restore it or retrain with `trace-forecast critic train`."
        )
    if "text_table_file" in doc:
        tpath = ckpt_dir / doc["text_table_file"]
        if not tpath.is_file():
            raise CheckpointError(f"rule-text table {tpath} named by {cpath} is missing")
        if sha256_file(tpath) != doc.get("text_table_sha256"):
            raise CheckpointError(
                f"rule-text table {tpath} does not match its config {cpath} (sha256 differs); "
                "restore it or retrain with `trace-forecast critic train`"
            )
    return cfg, wpath, doc
