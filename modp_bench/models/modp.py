"""MoDP: Mixture of Disentangled Prototypes (paper §4, Algorithm 1) on top of a trained HPT policy π_base.

* AEPD (§4.1, Eq. 2–7, :mod:`.aepd`): the interaction embedding x (mean of π's stem tokens, detached) is split
  by a dual-head encoder into agent and env features, projected onto prototype spaces P_α, P_ε.
* PPD (§4.2, Eq. 8–9, :mod:`.ppd`): K_α·K_ε binary masks over every trunk FFN weight matrix; the policy
  prototype π_kl is π_base with masked FFN weights. Masks start from the pair-weighted connection sensitivity of
  π_base (:meth:`MoDPPolicy.prepare`) and follow Eq. 12's momentum update (:meth:`MoDPPolicy.after_step`).
* DPR (§4.3, Eq. 10–11, :mod:`.routing`): â = Σ_kl w_α^k w_ε^l π_kl(x), exact (one batched trunk call over all
  pairs) or top-k (``route_topk``), trained with the imitation loss plus λ·L_AEPD.

Every choice made where the paper is ambiguous is in docs/method.md; the policy contract (``from_base``,
``prepare``, ``after_step``, ``diagnostics``) in docs/architecture.md.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ..config import bounded, load_section
from ..errors import BenchError
from ..policies import PolicySpec, register_spec
from . import aepd as A
from . import ppd
from . import routing as R
from .hpt import HPTPolicy
from .trunk import FFNWeights

IMITATION_LOSSES = ("smooth_l1", "mse")
#: Routings a run is evaluated under besides the learned one (:meth:`MoDPPolicy.evaluation_variants`).
ROUTE_VARIANTS = ("uniform", "wrong_pair")
EMBEDDINGS = ("mean", "agent_env_mean")
ROUTE_IMPLS = ("batched", "naive")


@dataclass
class MoDPConfig:
    """The ``modp:`` section of a method YAML (baselines/modp*.yaml); defaults are the shipped method."""

    num_prototypes: int = bounded(6, ge=1)  # K_α = K_ε (§5.1); P = K² policy prototypes
    proto_dim: int = bounded(64, ge=1)  # d_α = d_ε (§5.1; Eq. 5 needs them equal)
    # x: mean of all stem tokens [d] | agent_env_mean: agent-token mean ⊕ env-token mean [2d]
    embedding: str = bounded("mean", choices=EMBEDDINGS)
    encoder_hidden: int = bounded(256, ge=1)  # hidden width of the two-layer ReLU heads f_α, f_ε
    aepd_loss: bool = True  # Table 3 column "L_AEPD"
    lambda_aepd: float = bounded(1.0, ge=0.0)  # weight of L_AEPD beside the imitation loss (Alg. 1 lines 11-14)
    lambda_cr: float = bounded(1.0, ge=0.0)  # Eq. 4, compositional term
    lambda_o: float = bounded(0.1, ge=0.0)  # Eq. 7
    lambda_s: float = bounded(0.01, ge=0.0)  # Eq. 7
    # Eq. 6: entropy (shipped) | l1_as_printed (identically 2, zero gradient)
    sparsity: str = bounded("entropy", choices=tuple(A.SPARSITY_TERMS))
    # Eq. 11: smooth_l1 (HPT's, β from the HPT config) | mse (as printed)
    imitation_loss: str = bounded("smooth_l1", choices=IMITATION_LOSSES)
    gamma: float = bounded(0.05, ge=0.0, lt=1.0)  # Eq. 9 threshold on the per-(pair, matrix) max-normalised sensitivity
    route_topk: int = bounded(2, ge=0)  # Eq. 10: 0 = exact mixture over all pairs; k = k heaviest pairs per sample
    route_impl: str = bounded("batched", choices=ROUTE_IMPLS)  # exact mixture: batched (one trunk call) | naive
    mask_momentum: float = bounded(0.9, ge=0.0, lt=1.0)  # Eq. 12 λ
    mask_update_every: int = bounded(100, ge=1)  # steps between Eq. 12 updates (re-thresholding)
    proto_momentum: float = bounded(0.0, ge=0.0, lt=1.0)  # Alg. 1 line 15 for P_α, P_ε: 0 = gradient only
    cell_mean_momentum: float = bounded(0.9, ge=0.0, lt=1.0)  # running per-cell mean embedding (Eq. 4 target)
    sensitivity_batches: int = bounded(4, ge=1)  # batches for the initial masks (Eq. 9)
    prepare_batch_size: int = bounded(256, ge=1)  # samples per prepare() batch (AEPD warm-up and Eq. 9)
    aepd_warmup_steps: int = bounded(
        200, ge=0
    )  # L_AEPD-only steps before Eq. 9 (prototype weights must mean something)
    aepd_warmup_lr: float = bounded(1e-3, ge=0.0)
    policy_prototypes: bool = True  # Table 3 column "Policy Prototypes"
    agent_env_prototypes: bool = True  # Table 3 column "Agent-Env Prototypes"

    @classmethod
    def from_dict(cls, cfg: dict[str, Any] | None, source: str | None = None) -> MoDPConfig:
        """The typed section (:func:`modp_bench.config.load_section`); errors name ``modp.<key>``."""
        return load_section(cls, cfg, source, "modp")

    def check(self, source: Path | str | None = None) -> None:
        """Rules between fields (each field's own bounds are in its declaration)."""
        if not self.route_topk <= self.num_pairs:
            raise BenchError(f"must be in [0, {self.num_pairs}] (0 = exact)", source, "modp.route_topk")
        if self.route_impl == "naive" and self.route_topk != 0:
            raise BenchError("naive applies to the exact mixture only (route_topk: 0)", source, "modp.route_impl")
        if not (self.policy_prototypes or self.agent_env_prototypes):
            raise BenchError(
                "at least one of policy_prototypes / agent_env_prototypes must be true",
                source,
                "modp.policy_prototypes",
            )

    @property
    def num_pairs(self) -> int:
        return self.num_prototypes * self.num_prototypes

    def to_dict(self) -> dict:
        return asdict(self)


class MoDPPolicy(nn.Module):
    """MoDP over a copy of a trained HPT policy (π_base). Build it with :meth:`from_base`.

    Follows the policy contract of docs/architecture.md: ``forward``, ``compute_loss``, ``act``, hooks ``prepare``
    (before training, fresh runs only) and ``after_step``, plus ``diagnostics``. All state that training changes —
    parameters, binary masks, their soft running values and gradient window, the per-cell mean embeddings — is in
    ``state_dict`` (masks are buffers), so a checkpoint restores it exactly.
    """

    def __init__(self, base: HPTPolicy, cfg: MoDPConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.base = base
        d = base.cfg.d_model
        k = cfg.num_prototypes
        self.agents = list(base.agent_dims)
        self.envs = list(base.env_dims)
        self.agent_index = {a: i for i, a in enumerate(self.agents)}
        self.env_index = {e: i for i, e in enumerate(self.envs)}
        self.n_agent_tokens = base.cfg.n_latents
        d_x = 2 * d if cfg.embedding == "agent_env_mean" else d
        self.aepd = A.AEPD(d_x, k, k, cfg.proto_dim, cfg.encoder_hidden, use_prototypes=cfg.agent_env_prototypes)
        if not cfg.agent_env_prototypes:
            # Ablation: a learned softmax gate on the AEPD heads z_α ⊕ z_ε replaces w_α^k w_ε^l (Eq. 10).
            self.router = nn.Linear(2 * cfg.proto_dim, cfg.num_pairs)
        if not cfg.policy_prototypes:
            # Ablation: a single policy (π_base's trunk) conditioned on z̃_α ⊕ z̃_ε, added to every stem token;
            # zero-initialised so that training starts exactly at π_base.
            self.cond = nn.Linear(2 * cfg.proto_dim, d)
            nn.init.zeros_(self.cond.weight)
            nn.init.zeros_(self.cond.bias)
        dev = base.type_embed.device
        self._matrices: list[tuple[str, int, str]] = []
        if cfg.policy_prototypes:
            for i, (w1, w2) in enumerate(base.trunk.ffn_parameters()):
                for name, w in (("fc1", w1), ("fc2", w2)):
                    key = f"{i}_{name}"
                    shape = (cfg.num_pairs, *w.shape)
                    self.register_buffer(f"mask_{key}", torch.ones(shape, dtype=torch.bool, device=w.device))
                    self.register_buffer(f"soft_{key}", torch.ones(shape, device=w.device))
                    self.register_buffer(f"gacc_{key}", torch.zeros(shape, device=w.device))
                    self._matrices.append((key, i, name))
            self.register_buffer("gacc_mass", torch.zeros(cfg.num_pairs, device=dev))
        self.register_buffer("cell_x_mean", torch.zeros(len(self.agents), len(self.envs), d_x, device=dev))
        self.register_buffer(
            "cell_x_count", torch.zeros(len(self.agents), len(self.envs), dtype=torch.long, device=dev)
        )
        self.register_buffer("prepared", torch.zeros((), dtype=torch.bool, device=dev))
        if cfg.proto_momentum > 0 and cfg.agent_env_prototypes:
            self.register_buffer("proto_prev_agent", self.aepd.P_agent.detach().clone())
            self.register_buffer("proto_prev_env", self.aepd.P_env.detach().clone())
        self.prepare_log: dict[str, float] = {}
        # Routing mode (docs/method.md, "The mechanism check"): None = learned; set only by evaluation_variants().
        self._route_mode: str | None = None
        self._wrong_cache: dict[str, torch.Tensor] = {}  # cell -> fixed pair weights [P], per context entry
        self.wrong_pair_of: dict[str, str] = {}  # cell "a4:e5" -> the training cell whose weights it got
        self.wrong_pair_tv: dict[str, float] = {}  # cell -> total variation between its weights and those

    @classmethod
    def from_base(
        cls, base: HPTPolicy, cfg: dict[str, Any] | MoDPConfig | None, source: str | None = None
    ) -> MoDPPolicy:
        """MoDP on a deep copy of ``base`` (π_base stays untouched).

        ``cfg``: the ``modp:`` section of the method YAML, or the whole resolved method config (then its ``modp``
        key is used, and ``baselines/<method>.yaml`` names the file in errors). ``source`` names the YAML file in
        error messages.
        """
        if isinstance(cfg, dict) and "policy" in cfg:
            source = source or f"baselines/{cfg.get('method', 'modp')}.yaml"
            cfg = cfg.get("modp") or {}
        if not isinstance(cfg, MoDPConfig):
            cfg = MoDPConfig.from_dict(cfg, source)
        return cls(copy.deepcopy(base), cfg)

    @property
    def trunk(self) -> nn.Module:
        """π_base's trunk, which the masks act on (``--freeze-trunk`` fixes its weights; Eq. 12 still runs)."""
        return self.base.trunk

    # -- masks (Eq. 8) --------------------------------------------------------------------------------------------
    def _weight(self, block: int, name: str) -> torch.Tensor:
        return getattr(self.base.trunk.blocks[block], name).weight

    def masks(self, key: str) -> torch.Tensor:
        """The binary masks ``[P, out, in]`` of one FFN matrix (``key`` = ``"<block>_fc1"`` / ``"<block>_fc2"``)."""
        return getattr(self, f"mask_{key}")

    def mask_keep_fraction(self) -> float:
        """Mean fraction of FFN weights the masks keep (over pairs and matrices)."""
        if not self._matrices:
            return 1.0
        kept = sum(float(self.masks(k).sum()) for k, _, _ in self._matrices)
        total = sum(self.masks(k).numel() for k, _, _ in self._matrices)
        return kept / total

    def _ffn_weights(self, used: torch.Tensor | None) -> list[FFNWeights]:
        """Eq. 8 weights ``M_kl ⊙ W`` per block for the pairs ``used`` (None = all), hooked for Eq. 12.

        In training the gradient reaching each masked weight tensor is ``∂L/∂(M⊙W)``; ``∂L/∂M = W ⊙ ∂L/∂(M⊙W)``,
        so accumulating it (signed, over the update window) is all Eq. 12 needs.
        """
        track = self._tracking()
        out: list[list[torch.Tensor]] = [[None, None] for _ in self.base.trunk.blocks]  # type: ignore[list-item]
        for key, i, name in self._matrices:
            m = self.masks(key) if used is None else self.masks(key)[used]
            w_eff = ppd.masked_weights(m, self._weight(i, name))
            if track:
                if not w_eff.requires_grad:  # frozen trunk: Eq. 12 still needs ∂L/∂(M⊙W)
                    w_eff.requires_grad_(True)
                w_eff.register_hook(self._accumulate_hook(key, used))
            out[i][0 if name == "fc1" else 1] = w_eff
        return [(a, b) for a, b in out]

    def _accumulate_hook(self, key: str, used: torch.Tensor | None):
        acc = getattr(self, f"gacc_{key}")

        def hook(grad: torch.Tensor) -> None:
            with torch.no_grad():
                if used is None:
                    acc.add_(grad)
                else:
                    acc.index_add_(0, used, grad)

        return hook

    # -- embeddings and AEPD (Eq. 2-7) ------------------------------------------------------------------------
    def _check_cell(self, agent: str, env: str) -> None:
        for key, known, what in ((agent, self.agent_index, "agent"), (env, self.env_index, "env")):
            if key not in known:
                raise KeyError(f"{what} {key!r} has no stem (trained on {sorted(known)})")

    def _tokens(self, agent_obs: torch.Tensor, env_obs: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        self._check_cell(agent, env)
        return self.base.tokens(agent_obs, env_obs, agent, env)

    def embedding(self, tokens: torch.Tensor) -> torch.Tensor:
        """Interaction embedding x (§4.1) from the stem tokens ``[N, T, d]``, detached (docs/method.md, "x").

        ``mean``: the mean of all stem tokens ``[N, d]`` (what the trunk pools). ``agent_env_mean``: the mean of
        the agent tokens ⊕ the mean of the env tokens ``[N, 2d]``. Detached so that L_AEPD, whose
        reconstruction target is x itself, cannot shrink the stems' output to make reconstruction trivial; the
        stems are trained by the imitation loss through the trunk.
        """
        if self.cfg.embedding == "agent_env_mean":
            n = self.n_agent_tokens
            return torch.cat([tokens[:, :n].mean(1), tokens[:, n:].mean(1)], dim=-1).detach()
        return tokens.mean(dim=-2).detach()

    def _routing(self, enc: dict[str, torch.Tensor]) -> torch.Tensor:
        """Eq. 10 mixture weights over pairs ``[N, P]`` (a learned gate in the no-agent-env-prototypes ablation)."""
        if self.cfg.agent_env_prototypes:
            return R.pair_weights(enc["w_a"], enc["w_e"])
        return torch.softmax(self.router(torch.cat([enc["z_a"], enc["z_e"]], dim=-1)), dim=-1)

    def marginal_weights(self, enc: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """w_α, w_ε (Eq. 3), or the marginals of the learned gate over its K×K pair grid (ablation)."""
        if self.cfg.agent_env_prototypes:
            return enc["w_a"], enc["w_e"]
        k = self.cfg.num_prototypes
        wp = self._routing(enc).view(-1, k, k)
        return wp.sum(-1), wp.sum(-2)

    # -- the mechanism check: routing variants (docs/method.md, "The mechanism check") --------------------------
    def evaluation_variants(self) -> dict[str, contextlib.AbstractContextManager]:
        """The routings a run is evaluated under besides the learned one, as context managers.

        ``"uniform"``: the exact mixture over all P pairs with weights 1/P for every sample (``route_topk``
        ignored). ``"wrong_pair"``: every sample of a cell (agent, env) gets the pair weights of another training
        cell's mean embedding, ``wp(x̄_c')`` (:meth:`_wrong_pair_weights`), then ``route_topk`` as usual.
        ``forward``, ``act`` and ``compute_loss`` follow the variant inside the ``with``; leaving restores the
        learned routing. A variant changes no parameter or buffer: inside it nothing is tracked (no Eq. 12 window,
        no routing mass, no cell means), even in training mode with gradients on. Each manager can be entered
        again (and nested). ``{}`` without policy prototypes (there is no routing over them to vary); no
        ``"wrong_pair"`` when training saw a single cell (there is no other cell to route by).
        """
        if not self.cfg.policy_prototypes:
            return {}
        modes = [m for m in ROUTE_VARIANTS if m != "wrong_pair" or len(self._training_cells()) != 1]
        return {mode: _RoutingVariant(self, mode) for mode in modes}

    def variant_info(self) -> dict:
        """JSON-able record of the variants used so far: ``wrong_pair_of`` (cell ``"agent:env"`` -> the training
        cell whose mean embedding routed it) and ``wrong_pair_tv`` (cell -> total variation between the cell's
        own routing weights and the ones it got)."""
        return {
            "wrong_pair_of": dict(sorted(self.wrong_pair_of.items())),
            "wrong_pair_tv": {k: round(v, 6) for k, v in sorted(self.wrong_pair_tv.items())},
        }

    def _tracking(self) -> bool:
        """Whether this computation feeds Eq. 12's window, the routing mass and the cell means (training, under
        the learned routing)."""
        return self.training and torch.is_grad_enabled() and self._route_mode is None

    def _route(
        self, enc: dict[str, torch.Tensor], segments: list[tuple[int, int, str, str]], tokens: torch.Tensor | None
    ) -> torch.Tensor:
        """The mixture weights over pairs ``[N, P]`` under the current routing mode (learned: :meth:`_routing`).

        ``tokens`` (the stem tokens of the rows) are read only by ``wrong_pair``, for each cell's batch mean.
        """
        mode = self._route_mode
        if mode is None:
            return self._routing(enc)
        n, p = segments[-1][1], self.cfg.num_pairs
        if mode == "uniform":
            return enc["z_a"].new_full((n, p), 1.0 / p)
        if mode == "wrong_pair":
            assert tokens is not None
            x = self.embedding(tokens)
            return torch.cat([self._wrong_pair_weights(x[s:e], a, v).expand(e - s, p) for s, e, a, v in segments])
        raise ValueError(f"unknown routing mode {mode!r} (one of {', '.join(ROUTE_VARIANTS)})")

    def _training_cells(self) -> list[tuple[str, str]]:
        """The cells training saw (``cell_x_count > 0``), sorted by (agent, env)."""
        seen = (self.cell_x_count > 0).nonzero().tolist()
        return sorted((self.agents[a], self.envs[e]) for a, e in seen)

    def _wrong_pair_weights(self, x: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        """The fixed pair weights ``[P]`` of cell (agent, env) under ``wrong_pair``; ``x``: its rows' embeddings.

        Candidates: the training cells other than (agent, env) that share neither its agent nor its env, or, if
        there are none, every other training cell. Of those, the cell c' whose ``wp(x̄_c')`` (its running mean
        embedding through the AEPD encoder and :meth:`_routing`, as any sample) is farthest in total variation from
        the weights of this batch's mean embedding (ties: the first in sorted order). Chosen at the cell's first
        batch in a ``with`` and kept for the rest of it, so that one evaluation uses one c' throughout.
        """
        key = f"{agent}:{env}"
        if key not in self._wrong_cache:
            others = [c for c in self._training_cells() if c != (agent, env)]
            if not others:
                raise BenchError(f"wrong_pair routing of {key} needs another training cell (has prepare() run?)")
            disjoint = [c for c in others if c[0] != agent and c[1] != env]
            cands = disjoint or others
            own = self._routing(self.aepd.encode(x.mean(0, keepdim=True)))[0]
            means = torch.stack([self.cell_x_mean[self.agent_index[a], self.env_index[e]] for a, e in cands])
            wps = self._routing(self.aepd.encode(means.to(x.dtype)))  # [C, P]
            tv = (0.5 * (wps - own).abs().sum(-1)).tolist()
            best = 0
            for i, d in enumerate(tv):
                if d > tv[best]:
                    best = i
            self._wrong_cache[key] = wps[best].detach()
            self.wrong_pair_of[key] = f"{cands[best][0]}:{cands[best][1]}"
            self.wrong_pair_tv[key] = float(tv[best])
        return self._wrong_cache[key]

    def _aepd_losses(
        self, x: torch.Tensor, enc: dict[str, torch.Tensor], segments: list[tuple[int, int, str, str]]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Eq. 7 over a multi-cell batch (``segments``: ``(start, end, agent, env)`` rows of x per cell)."""
        cfg = self.cfg
        zt_a, zt_e = enc["zt_a"], enc["zt_e"]
        scale = x.var(0, unbiased=False).mean().clamp_min(1e-8) if x.shape[0] > 1 else x.new_ones(())
        rec = A.reconstruction_loss(self.aepd.decode(zt_a, zt_e), x, scale)
        m = min(e - s for s, e, _, _ in segments)
        za = torch.stack([zt_a[s : s + m] for s, _, _, _ in segments])
        ze = torch.stack([zt_e[s : s + m] for s, _, _, _ in segments])
        a_idx = torch.tensor([self.agent_index[a] for _, _, a, _ in segments], device=x.device)
        e_idx = torch.tensor([self.env_index[e] for _, _, _, e in segments], device=x.device)
        comp = A.compositional_loss(
            self.aepd.decoder, za, ze, a_idx, e_idx, self.cell_x_mean, self.cell_x_count > 0, scale
        )
        l_cr = A.cr_loss(rec, comp, cfg.lambda_cr)
        l_o = A.orthogonality_loss(zt_a, zt_e)
        if cfg.agent_env_prototypes:
            l_s = A.sparsity_loss(enc["w_a"], enc["w_e"], cfg.sparsity)
        else:
            l_s = x.new_zeros(())  # no prototype weights to sparsify
        total = A.aepd_loss(l_cr, l_o, l_s, cfg.lambda_o, cfg.lambda_s)
        logs = {"aepd_loss": total, "l_rec": rec, "l_comp": comp, "l_o": l_o, "l_s": l_s}
        return total, {k: float(v.detach()) for k, v in logs.items()}

    @torch.no_grad()
    def _update_cell_means(self, x: torch.Tensor, segments: list[tuple[int, int, str, str]]) -> None:
        """Running mean of x per training cell (the compositional target of Eq. 4); marks the cell as training."""
        mu = self.cfg.cell_mean_momentum
        for s, e, agent, env in segments:
            a, v = self.agent_index[agent], self.env_index[env]
            batch_mean = x[s:e].mean(0)
            if self.cell_x_count[a, v] == 0:
                self.cell_x_mean[a, v] = batch_mean
            else:
                self.cell_x_mean[a, v].mul_(mu).add_(batch_mean, alpha=1.0 - mu)
            self.cell_x_count[a, v] += e - s

    # -- policy (Eq. 8, 10) -------------------------------------------------------------------------------------
    def _actions(
        self, tokens: torch.Tensor, enc: dict[str, torch.Tensor], segments: list[tuple[int, int, str, str]]
    ) -> tuple[list[torch.Tensor], dict[str, float]]:
        """Eq. 10 for a multi-cell batch: one trunk computation for all cells; heads per cell. -> ``[b, H, A]``s."""
        cfg, base = self.cfg, self.base
        logs: dict[str, float] = {}
        if not cfg.policy_prototypes:
            cond = self.cond(torch.cat([enc["zt_a"], enc["zt_e"]], dim=-1))
            pooled = base.trunk(tokens + cond.unsqueeze(-2))
            return [base.head(pooled[s:e], a) for s, e, a, _ in segments], logs
        wp = self._route(enc, segments, tokens)
        track = self._tracking()
        if cfg.route_topk == 0 or self._route_mode == "uniform":
            pooled = R.trunk_exact(base.trunk, tokens, self._ffn_weights(None))  # [N, P, d]
            weights = wp
            if track:
                self.gacc_mass += wp.detach().sum(0)
        else:
            idx, weights, mass = R.topk_pairs(wp, cfg.route_topk)
            pooled = R.trunk_grouped(base.trunk, tokens, idx, self._ffn_weights)  # [N, k, d]
            logs["route_mass"] = float(mass.detach().mean())
            if track:
                self.gacc_mass.index_add_(0, idx.reshape(-1), weights.detach().reshape(-1))
        preds = [R.mix(base.head(pooled[s:e], a), weights[s:e]) for s, e, a, _ in segments]
        return preds, logs

    def forward(self, agent_obs: torch.Tensor, env_obs: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        """Normalised action chunk ``[B, H, A]`` for one cell (Eq. 10)."""
        tokens = self._tokens(agent_obs, env_obs, agent, env)
        enc = self.aepd.encode(self.embedding(tokens))
        if self.cfg.route_impl == "naive" and self.cfg.policy_prototypes:
            return self._naive(agent_obs, env_obs, agent, env, enc)
        preds, _ = self._actions(tokens, enc, [(0, tokens.shape[0], agent, env)])
        return preds[0]

    def forward_naive(self, agent_obs: torch.Tensor, env_obs: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        """Eq. 10 literally: P separate forwards of π_base with masked FFN weights, weighted and summed."""
        enc = self.aepd.encode(self.embedding(self._tokens(agent_obs, env_obs, agent, env)))
        return self._naive(agent_obs, env_obs, agent, env, enc)

    def _naive(self, agent_obs, env_obs, agent: str, env: str, enc: dict[str, torch.Tensor]) -> torch.Tensor:
        tokens = self._tokens(agent_obs, env_obs, agent, env) if self._route_mode == "wrong_pair" else None
        wp = self._route(enc, [(0, int(agent_obs.shape[0]), agent, env)], tokens)
        out = 0.0
        for p in range(self.cfg.num_pairs):
            pair = torch.tensor([p], device=wp.device)
            weights = [(w1[0], w2[0]) for w1, w2 in self._ffn_weights(pair)]
            out = out + wp[:, p, None, None] * self.base(agent_obs, env_obs, agent, env, ffn_weights=weights)
        if self._tracking():
            self.gacc_mass += wp.detach().sum(0)
        return out

    @torch.no_grad()
    def act(self, agent_obs: torch.Tensor, env_obs: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        """The first action of the predicted chunk, ``[B, A]`` (as HPT)."""
        return self(agent_obs, env_obs, agent, env)[:, 0]

    # -- training ---------------------------------------------------------------------------------------------
    def imitation_loss(self, pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Eq. 11 over valid chunk steps: HPT's smooth-L1 (default) or the printed squared error (``mse``)."""
        return self._per_sample_loss(pred, target, valid).sum() / valid.to(pred.dtype).sum().clamp_min(1.0)

    def _per_sample_loss(self, pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Sum over valid chunk steps of the per-step loss (mean over action dims), ``[B]``."""
        if self.cfg.imitation_loss == "mse":
            per = F.mse_loss(pred, target, reduction="none").mean(-1)
        else:
            per = F.smooth_l1_loss(pred, target, beta=self.base.cfg.smooth_l1_beta, reduction="none").mean(-1)
        return (per * valid.to(per.dtype)).sum(-1)

    def _encode_batches(
        self, batches: list[dict]
    ) -> tuple[torch.Tensor, torch.Tensor, list[tuple[int, int, str, str]]]:
        """Stem tokens of every cell ``[N, T, d]`` (one stem call per agent and per env, as
        ``HPTPolicy.forward_cells``), the embeddings x ``[N, d]`` and the cells' row ranges."""
        for b in batches:
            self._check_cell(b["agent"], b["env"])
        base = self.base
        sizes = [int(b["agent_obs"].shape[0]) for b in batches]

        def grouped(key: str, obs: str, stems: nn.ModuleDict, type_id: int) -> list[torch.Tensor]:
            groups: dict[str, list[int]] = {}
            for i, b in enumerate(batches):
                groups.setdefault(b[key], []).append(i)
            out: list[torch.Tensor] = [torch.empty(0)] * len(batches)
            for name, idx in groups.items():
                y = stems[name](torch.cat([batches[i][obs] for i in idx])) + base.type_embed[type_id]
                for i, part in zip(idx, y.split([sizes[i] for i in idx]), strict=True):
                    out[i] = part
            return out

        ta = grouped("agent", "agent_obs", base.agent_stems, 0)
        te = grouped("env", "env_obs", base.env_stems, 1)
        tokens = torch.cat([torch.cat([a, e], dim=1) for a, e in zip(ta, te, strict=True)])
        segments, start = [], 0
        for b, n in zip(batches, sizes, strict=True):
            segments.append((start, start + n, b["agent"], b["env"]))
            start += n
        return tokens, self.embedding(tokens), segments

    def compute_loss(self, batches: list[dict]) -> tuple[torch.Tensor, dict[str, float]]:
        """Alg. 1 lines 6-13: ``L = L_P (Eq. 11, mean over cells) + λ_AEPD · L_AEPD (Eq. 7)``."""
        cfg = self.cfg
        tokens, x, segments = self._encode_batches(batches)
        if self._tracking():
            self._update_cell_means(x, segments)
        enc = self.aepd.encode(x)
        if cfg.route_impl == "naive" and cfg.policy_prototypes:
            preds = [
                self._naive(b["agent_obs"], b["env_obs"], b["agent"], b["env"], _slice(enc, s, e))
                for b, (s, e, _, _) in zip(batches, segments, strict=True)
            ]
            logs: dict[str, float] = {}
        else:
            preds, logs = self._actions(tokens, enc, segments)
        l_p = torch.stack(
            [self.imitation_loss(p, b["actions"], b["valid"]) for p, b in zip(preds, batches, strict=True)]
        ).mean()
        loss = l_p
        logs["action_loss"] = float(l_p.detach())
        if cfg.aepd_loss:
            l_aepd, aepd_logs = self._aepd_losses(x, enc, segments)
            loss = loss + cfg.lambda_aepd * l_aepd
            logs.update(aepd_logs)
        logs["loss"] = float(loss.detach())
        if cfg.policy_prototypes:
            logs["mask_keep"] = self._keep_cache()
        return loss, logs

    def _keep_cache(self) -> float:
        if getattr(self, "_keep", None) is None:
            self._keep = self.mask_keep_fraction()
        return self._keep

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):  # type: ignore[override]
        self._keep = None
        self._wrong_cache = {}
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    # -- hooks ------------------------------------------------------------------------------------------------
    def prepare(self, dataset: Any) -> dict[str, float]:
        """Before training (fresh runs only; a checkpoint restores what this computes).

        1. Mark the training cells and fill their running mean embeddings (Eq. 4 targets).
        2. Warm up AEPD on L_AEPD alone for ``aepd_warmup_steps`` (π_base frozen): Eq. 9 weights each sample by
           its prototype weights, which mean nothing before AEPD has been trained. Skipped without L_AEPD.
        3. PPD (Eq. 9): pair-weighted connection sensitivity of π_base over ``sensitivity_batches`` batches,
           normalised per (pair, matrix) by its max, thresholded at γ -> initial masks.

        ``dataset``: a :class:`~modp_bench.data.dataset.ChunkDataset` (``sample(batch_size, generator)``); the
        batches come from a generator seeded by one draw of the global torch RNG (train.py seeds it), so prepare is
        deterministic. Returns (and keeps in ``prepare_log``) a few numbers worth logging.
        """
        cfg = self.cfg
        seed = int(torch.randint(0, 2**62, (1,)))
        generator = torch.Generator().manual_seed(seed)
        source = _batch_source(dataset, cfg.prepare_batch_size, generator, self.base.type_embed.device)
        log: dict[str, float] = {}
        was_training = self.training
        self.train()
        if cfg.aepd_loss and cfg.aepd_warmup_steps > 0:
            opt = torch.optim.Adam(self.aepd.parameters(), lr=cfg.aepd_warmup_lr)
            for step in range(cfg.aepd_warmup_steps):
                batches = next(source)
                with torch.no_grad():
                    _, x, segments = self._encode_batches(batches)
                    self._update_cell_means(x, segments)
                loss, logs = self._aepd_losses(x, self.aepd.encode(x), segments)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                if step == 0:
                    log["warmup_aepd_loss_first"] = logs["aepd_loss"]
            log["warmup_aepd_loss_last"] = logs["aepd_loss"]
            if cfg.proto_momentum > 0 and cfg.agent_env_prototypes:  # the momentum starts from the warmed-up P
                with torch.no_grad():
                    self.proto_prev_agent.copy_(self.aepd.P_agent)
                    self.proto_prev_env.copy_(self.aepd.P_env)
        if cfg.policy_prototypes:
            grads = {key: None for key, _, _ in self._matrices}
            for _ in range(cfg.sensitivity_batches):
                batches = next(source)
                for key, g in self._pair_gradients(batches).items():
                    grads[key] = g if grads[key] is None else grads[key] + g
            with torch.no_grad():
                for key, i, name in self._matrices:
                    sens = ppd.connection_sensitivity(self._weight(i, name), grads[key] / cfg.sensitivity_batches)
                    norm = ppd.normalise_sensitivity(sens)
                    getattr(self, f"soft_{key}").copy_(norm)
                    self.masks(key).copy_(ppd.threshold_masks(norm, cfg.gamma))
                    getattr(self, f"gacc_{key}").zero_()
                self.gacc_mass.zero_()
            self._keep = None
            log["mask_keep"] = self.mask_keep_fraction()
            log["mask_jaccard"] = self.mask_overlap()
            log.update(self._initial_losses(next(source)))
        elif cfg.aepd_warmup_steps == 0 or not cfg.aepd_loss:
            for _ in range(cfg.sensitivity_batches):  # still mark the training cells
                with torch.no_grad():
                    _, x, segments = self._encode_batches(next(source))
                    self._update_cell_means(x, segments)
        self.prepared.fill_(True)
        self.train(was_training)
        self.prepare_log = log
        return log

    @torch.no_grad()
    def _initial_losses(self, batches: list[dict]) -> dict[str, float]:
        """Imitation loss of π_base and of the freshly masked mixture on one batch (how much the masks cost)."""
        tokens, x, segments = self._encode_batches(batches)
        pooled = self.base.trunk(tokens)
        preds, logs = self._actions(tokens, self.aepd.encode(x), segments)

        def mean_loss(ps: list[torch.Tensor]) -> float:
            return float(
                torch.stack(
                    [self.imitation_loss(p, b["actions"], b["valid"]) for p, b in zip(ps, batches, strict=True)]
                ).mean()
            )

        base_preds = [self.base.head(pooled[s:e], a) for s, e, a, _ in segments]
        out = {"base_loss": mean_loss(base_preds), "initial_loss": mean_loss(preds)}
        if "route_mass" in logs:
            out["initial_route_mass"] = logs["route_mass"]
        return out

    def _pair_gradients(self, batches: list[dict]) -> dict[str, torch.Tensor]:
        """Eq. 9's ``∂L_kl/∂W`` of π_base (unmasked) for every pair, from one backward pass.

        ``L_kl = Σ_i c_kl,i ℓ_i`` with ``c_kl,i = w_α,i^k w_ε,i^l / Σ_j w_α,j^k w_ε,j^l`` (the samples pair (k, l)
        explains); per-sample Linear gradients (:func:`ppd.per_sample_linear_grads`) combine into all pairs'.
        """
        with torch.no_grad():
            tokens, x, segments = self._encode_batches(batches)
            wp = self._routing(self.aepd.encode(x))  # [N, P]
            self._update_cell_means(x, segments)
        coef = (wp / wp.sum(0, keepdim=True).clamp_min(1e-12)).T  # [P, N]
        captured: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        handles = []
        for key, i, name in self._matrices:
            module = getattr(self.base.trunk.blocks[i], name)

            def fwd(mod, inp, out, key=key):
                captured[key] = (inp[0].detach(), out)

            handles.append(module.register_forward_hook(fwd))
        # A frozen trunk (--freeze-trunk) still needs the graph through its matrices for these gradients.
        frozen = [w for w in self.base.trunk.parameters() if not w.requires_grad]
        for w in frozen:
            w.requires_grad_(True)
        try:
            pooled = self.base.trunk(tokens)
            per_sample = torch.cat(
                [
                    self._per_sample_loss(self.base.head(pooled[s:e], a), b["actions"], b["valid"])
                    / b["valid"].to(pooled.dtype).sum(-1).clamp_min(1.0)
                    for (s, e, a, _), b in zip(segments, batches, strict=True)
                ]
            )
            keys = [key for key, _, _ in self._matrices]
            outs = torch.autograd.grad(per_sample.sum(), [captured[k][1] for k in keys])
        finally:
            for h in handles:
                h.remove()
            for w in frozen:
                w.requires_grad_(False)
        result = {}
        for key, gout in zip(keys, outs, strict=True):
            g = ppd.per_sample_linear_grads(captured[key][0], gout)  # [N, out, in]
            result[key] = (coef @ g.flatten(1)).view(-1, *g.shape[1:])
        return result

    def after_step(self, step: int) -> None:
        """After each optimiser step: Alg. 1 line 15 (prototype momentum) and Eq. 12 every ``mask_update_every``."""
        cfg = self.cfg
        if cfg.proto_momentum > 0 and cfg.agent_env_prototypes:
            with torch.no_grad():
                for p, prev in ((self.aepd.P_agent, self.proto_prev_agent), (self.aepd.P_env, self.proto_prev_env)):
                    p.mul_(1.0 - cfg.proto_momentum).add_(prev, alpha=cfg.proto_momentum)
                    prev.copy_(p)
        if cfg.policy_prototypes and step % cfg.mask_update_every == 0:
            self.update_masks()

    @torch.no_grad()
    def update_masks(self) -> None:
        """Eq. 12 (docs/method.md): EMA of the normalised ``|∇_M L_P|`` over the window, re-thresholded at γ.

        Each pair's update rate is scaled by its share of the routing mass in the window relative to the most
        used pair ("more relevant prototypes receiving stronger updates"); an unused pair keeps its mask.
        """
        mass = self.gacc_mass
        if float(mass.max()) <= 0:
            return
        relevance = mass / mass.max()
        for key, i, name in self._matrices:
            acc = getattr(self, f"gacc_{key}")
            norm = ppd.normalise_sensitivity(ppd.connection_sensitivity(self._weight(i, name), acc))
            soft = getattr(self, f"soft_{key}")
            ppd.momentum_update(soft, norm, self.cfg.mask_momentum, relevance)
            self.masks(key).copy_(ppd.threshold_masks(soft, self.cfg.gamma))
            acc.zero_()
        mass.zero_()
        self._keep = None

    # -- diagnostics ------------------------------------------------------------------------------------------
    @torch.no_grad()
    def mask_overlap(self) -> float:
        """Mean Jaccard overlap of the kept-weight sets of two different pairs (1 = all masks identical)."""
        if not self._matrices or self.cfg.num_pairs < 2:
            return 1.0
        inter = union = None
        for key, _, _ in self._matrices:
            m = self.masks(key).flatten(1).float()  # [P, n]
            i = m @ m.T
            u = m.sum(1, keepdim=True) + m.sum(1) - i
            inter = i if inter is None else inter + i
            union = u if union is None else union + u
        jac = inter / union.clamp_min(1.0)
        p = jac.shape[0]
        return float((jac.sum() - jac.diagonal().sum()) / (p * (p - 1)))

    @torch.no_grad()
    def diagnostics(self, batches: list[tuple[str, str, torch.Tensor, torch.Tensor]]) -> dict:
        """Prototype diagnostics over evaluation data (a list of ``(agent, env, agent_obs, env_obs)``).

        Mean w_α per agent, mean w_ε per env, purity of argmax prototypes (NMI and majority-vote accuracy, also
        against the *other* factor: low agent-prototype/env NMI means disentangled), routing mass of the kept
        pairs, mask statistics. JSON-able (:mod:`modp_bench.diagnostics`).
        """
        from ..diagnostics import prototype_diagnostics

        was = self.training
        self.eval()
        wa, we, wps, agents, envs = [], [], [], [], []
        for agent, env, agent_obs, env_obs in batches:
            enc = self.aepd.encode(self.embedding(self._tokens(agent_obs, env_obs, agent, env)))
            a, e = self.marginal_weights(enc)
            wa.append(a)
            we.append(e)
            wps.append(self._routing(enc))
            agents += [agent] * a.shape[0]
            envs += [env] * a.shape[0]
        self.train(was)
        out = prototype_diagnostics(torch.cat(wa).cpu().numpy(), torch.cat(we).cpu().numpy(), agents, envs)
        out["method_config"] = {
            "num_prototypes": self.cfg.num_prototypes,
            "route_topk": self.cfg.route_topk,
            "agent_env_prototypes": self.cfg.agent_env_prototypes,
            "policy_prototypes": self.cfg.policy_prototypes,
        }
        if self.cfg.route_topk > 0 and self.cfg.policy_prototypes:
            _, _, mass = R.topk_pairs(torch.cat(wps), self.cfg.route_topk)
            out["route_mass_mean"] = float(mass.mean())
            out["route_mass_min"] = float(mass.min())
        if self.cfg.policy_prototypes:
            out["mask_keep"] = self.mask_keep_fraction()
            out["mask_jaccard"] = self.mask_overlap()
        return out


class _RoutingVariant(contextlib.AbstractContextManager):
    """Inside the ``with``, ``policy`` routes by ``mode`` (:meth:`MoDPPolicy.evaluation_variants`); leaving restores
    the mode (and the wrong-pair choices) that held before. Reusable and nestable."""

    def __init__(self, policy: MoDPPolicy, mode: str) -> None:
        self.policy, self.mode = policy, mode
        self._saved: list[tuple[str | None, dict[str, torch.Tensor]]] = []

    def __enter__(self) -> MoDPPolicy:
        p = self.policy
        self._saved.append((p._route_mode, p._wrong_cache))
        p._route_mode, p._wrong_cache = self.mode, {}
        return p

    def __exit__(self, *exc: object) -> None:
        p = self.policy
        p._route_mode, p._wrong_cache = self._saved.pop()


def _slice(enc: dict[str, torch.Tensor], s: int, e: int) -> dict[str, torch.Tensor]:
    return {k: v[s:e] for k, v in enc.items()}


def _batch_source(
    dataset: Any, batch_size: int, generator: torch.Generator, device: torch.device
) -> Iterator[list[dict]]:
    """Endless stream of balanced training batches ``dataset.sample(batch_size, generator)`` (ChunkDataset)."""
    from ..data.dataset import to_device

    while True:
        yield to_device(dataset.sample(batch_size, generator), device)


def _modp_from_base(base: nn.Module, cfg: Any, file: Path | str) -> MoDPPolicy:
    """MoDP on π_base ``base`` (a finished ``hpt`` run) with the run's ``modp:`` section."""
    return MoDPPolicy.from_base(base, cfg.section("modp"), source=str(file))


register_spec(
    PolicySpec("modp", None, base_policy="hpt", from_base=_modp_from_base, sections={"modp": MoDPConfig}),
    __name__,
)
