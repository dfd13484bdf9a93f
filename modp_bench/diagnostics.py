"""Prototype diagnostics for MoDP: does AEPD disentangle agents from environments at all?

The paper claims (§4.1) that w_α identifies the agent and w_ε the environment but never measures it. Over
evaluation data these functions report

* the mean w_α per agent and the mean w_ε per env (the heatmap :func:`write_heatmap` draws);
* for the argmax prototypes: normalised mutual information (NMI, arithmetic normalisation) with the true agent /
  env, **purity** (each prototype votes for its majority label; share of samples whose label wins) and
  **consistency** (each label votes for its majority prototype; share of samples on it);
* leakage: NMI of the agent prototypes with the env and of the env prototypes with the agent (near 0 when the
  two factors are disentangled);
* chance levels beside them: ``nmi_chance``, the mean NMI of the same assignment with the labels randomly
  permuted (20 permutations, numpy Generator seed 0), and ``purity_chance``, the majority label's share (the
  purity of putting every sample in one cluster). A score is informative only as far as it exceeds its chance
  level: with few labels or few samples, NMI and purity are far from 0 by chance alone.

Everything is plain numpy and JSON-able; ``run.py`` stores it as ``metrics.json["diagnostics"]``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def _codes(labels: Sequence[str]) -> tuple[np.ndarray, int]:
    """Integer codes of ``labels`` (their index in the sorted distinct labels) and the number of labels."""
    names, codes = np.unique(np.asarray(labels, dtype=str), return_inverse=True)
    return codes.reshape(-1), len(names)


def _table(codes: np.ndarray, n_labels: int, clusters: np.ndarray) -> np.ndarray:
    table = np.zeros((n_labels, int(clusters.max()) + 1 if clusters.size else 0))
    np.add.at(table, (codes, clusters), 1.0)
    return table


def _contingency(labels: Sequence[str], clusters: np.ndarray) -> np.ndarray:
    codes, n_labels = _codes(labels)
    return _table(codes, n_labels, np.asarray(clusters, dtype=int))


def _entropy(p: np.ndarray) -> float:
    p = p[p > 0]
    return float(-(p * np.log(p)).sum())


def _nmi_of_table(table: np.ndarray) -> float:
    n = table.sum()
    if n == 0:
        return 0.0
    p = table / n
    pl, pc = p.sum(1), p.sum(0)
    hl, hc = _entropy(pl), _entropy(pc)
    if hl == 0 and hc == 0:
        return 1.0
    nz = p > 0
    mi = float((p[nz] * np.log(p[nz] / np.outer(pl, pc)[nz])).sum())
    return max(0.0, mi / ((hl + hc) / 2))


def nmi(labels: Sequence[str], clusters: np.ndarray) -> float:
    """Normalised mutual information ``I(L; C) / ((H(L) + H(C)) / 2)``; 1 when both are constant and equal."""
    return _nmi_of_table(_contingency(labels, clusters))


#: Label permutations behind :func:`nmi_chance` and the numpy Generator seed that draws them.
CHANCE_PERMUTATIONS = 20
CHANCE_SEED = 0


def nmi_chance(
    labels: Sequence[str], clusters: np.ndarray, permutations: int = CHANCE_PERMUTATIONS, seed: int = CHANCE_SEED
) -> float:
    """The NMI that the same assignment reaches by chance: mean :func:`nmi` over ``permutations`` random
    permutations of the labels (``numpy.random.default_rng(seed)``), clusters and label counts unchanged."""
    codes, n_labels = _codes(labels)
    clusters = np.asarray(clusters, dtype=int)
    if codes.size == 0:
        return 0.0
    rng = np.random.default_rng(seed)
    scores = [_nmi_of_table(_table(rng.permutation(codes), n_labels, clusters)) for _ in range(permutations)]
    return float(np.mean(scores))


def purity(labels: Sequence[str], clusters: np.ndarray) -> float:
    """Share of samples whose label is the majority label of their cluster (prototype -> label)."""
    table = _contingency(labels, np.asarray(clusters, dtype=int))
    return float(table.max(0).sum() / max(table.sum(), 1.0))


def purity_chance(labels: Sequence[str]) -> float:
    """The majority label's share of the samples: the purity of one cluster holding every sample (the least any
    assignment reaches)."""
    codes, n_labels = _codes(labels)
    if codes.size == 0:
        return 0.0
    return float(np.bincount(codes, minlength=n_labels).max() / codes.size)


def consistency(labels: Sequence[str], clusters: np.ndarray) -> float:
    """Share of samples on their label's majority cluster (label -> prototype)."""
    table = _contingency(labels, np.asarray(clusters, dtype=int))
    return float(table.max(1).sum() / max(table.sum(), 1.0))


def prototype_diagnostics(w_agent: np.ndarray, w_env: np.ndarray, agents: Sequence[str], envs: Sequence[str]) -> dict:
    """Diagnostics of prototype weights ``w_agent [N, K_α]``, ``w_env [N, K_ε]`` for samples with true labels."""
    w_agent, w_env = np.asarray(w_agent, dtype=float), np.asarray(w_env, dtype=float)
    if not (len(w_agent) == len(w_env) == len(agents) == len(envs)) or len(agents) == 0:
        raise ValueError("prototype_diagnostics needs the same non-zero number of samples everywhere")
    ca, ce = w_agent.argmax(1), w_env.argmax(1)

    def means(w: np.ndarray, labels: Sequence[str]) -> dict[str, list[float]]:
        lab = np.asarray(labels)
        return {x: [round(float(v), 6) for v in w[lab == x].mean(0)] for x in sorted(set(labels))}

    def scores(labels: Sequence[str], clusters: np.ndarray) -> dict[str, float]:
        return {
            "nmi": round(nmi(labels, clusters), 6),
            "nmi_chance": round(nmi_chance(labels, clusters), 6),
            "purity": round(purity(labels, clusters), 6),
            "purity_chance": round(purity_chance(labels), 6),
            "consistency": round(consistency(labels, clusters), 6),
        }

    def mean_entropy(w: np.ndarray) -> float:
        ent = -(w * np.log(np.clip(w, 1e-12, None))).sum(1)
        return round(float(ent.mean() / np.log(w.shape[1])) if w.shape[1] > 1 else 0.0, 6)

    return {
        "samples": len(agents),
        "agent_weights": means(w_agent, agents),
        "env_weights": means(w_env, envs),
        "agent_purity": scores(agents, ca),
        "env_purity": scores(envs, ce),
        "leakage": {
            "agent_prototypes_vs_env_nmi": round(nmi(envs, ca), 6),
            "agent_prototypes_vs_env_nmi_chance": round(nmi_chance(envs, ca), 6),
            "env_prototypes_vs_agent_nmi": round(nmi(agents, ce), 6),
            "env_prototypes_vs_agent_nmi_chance": round(nmi_chance(agents, ce), 6),
        },
        "mean_normalised_entropy": {"agent": mean_entropy(w_agent), "env": mean_entropy(w_env)},
    }


def write_heatmap(diag: dict, path: str | Path, title: str | None = None) -> Path:
    """PNG heatmap: mean w_α per agent (left) and mean w_ε per env (right), with the purity scores."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    panels = [
        ("agent", diag["agent_weights"], diag["agent_purity"], "agent prototype k"),
        ("env", diag["env_weights"], diag["env_purity"], "env prototype l"),
    ]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    for ax, (what, weights, score, xlabel) in zip(axes, panels, strict=True):
        names = list(weights)
        mat = np.array([weights[n] for n in names])
        im = ax.imshow(mat, vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
        ax.set_yticks(range(len(names)), names)
        ax.set_xticks(range(mat.shape[1]), [str(i) for i in range(mat.shape[1])])
        ax.set_xlabel(xlabel)
        for r in range(mat.shape[0]):
            for c in range(mat.shape[1]):
                ax.text(
                    c,
                    r,
                    f"{mat[r, c]:.2f}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if mat[r, c] < 0.6 else "black",
                )
        ax.set_title(f"mean w per {what}: NMI {score['nmi']:.2f}, purity {score['purity']:.2f}")
        fig.colorbar(im, ax=ax, shrink=0.8)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def heatmap_from_metrics(metrics_json: str | Path, png: str | Path | None = None) -> Path:
    """Draw the heatmap of a run folder's ``metrics.json["diagnostics"]`` (default: ``prototypes.png`` beside it)."""
    metrics_json = Path(metrics_json)
    data = json.loads(metrics_json.read_text())
    if "diagnostics" not in data:
        raise KeyError(f"{metrics_json} has no 'diagnostics' (not a MoDP run?)")
    title = f"{data.get('method', '?')} · {data.get('group', '?')} · seed {data.get('seed', '?')}"
    return write_heatmap(data["diagnostics"], png or metrics_json.with_name("prototypes.png"), title)
