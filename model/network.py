"""Social Attention (Vemula, Muelling, Oh, ICRA 2018), vectorised over (batch, agents, agents).

Shapes: B batch, N agents (padded; `present` masks who is there), E embedding (64),
H edge hidden (256), Hn node hidden (128), D attention dim (64). Positions in metres,
one step = 0.4 s. Edge tensors are indexed [b, v, u]: the edge from node v to its
neighbour u, feature pos_u - pos_v. With neighbourhoods (ModelConfig.neighbours = k), v has K =
min(k, N - 1) edge slots instead of N: [b, v, j] is the edge to agent edge_to[b, v, j], one of
its k nearest within radius_m, so a step costs O(N k) instead of O(N^2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "ARCHS",
    "CrowdModel",
    "CrowdState",
    "Frame",
    "ModelConfig",
    "Modes",
    "ModesHead",
    "Rollout",
    "SocialAttention",
    "StepOutput",
    "draw_gaussian",
    "gaussian_nll",
    "sample_gaussian",
]

NEG = -1e4  # masked score; finite so a row with no neighbour stays finite
NO_EDGE = 2**40  # an empty neighbourhood slot (sorts after every agent index)
Arch = Literal["social-attention", "social-lstm", "lstm"]
ARCHS: tuple[Arch, ...] = ("social-attention", "social-lstm", "lstm")


def _full(x: Tensor) -> Tensor:
    """Half-precision results (under autocast) back to fp32; fp32/fp64 unchanged."""
    return x.float() if x.dtype in (torch.bfloat16, torch.float16) else x


HEADING_DECAY = 0.5  # the agent frame's default (see update_heading)


@dataclass(frozen=True)
class ModelConfig:
    """Sizes follow the paper; the flags below select our variant or the paper's."""

    arch: Arch = "social-attention"  # the baselines live in model/baselines.py
    node_input: Literal["velocity", "position"] = "velocity"  # paper: absolute position
    attention_scale: Literal["sqrt", "paper"] = "sqrt"  # 1/sqrt(D) or paper's m/sqrt(D)
    residual: bool = True  # mean = constant-velocity step + learned correction
    embed: int = 64
    edge_hidden: int = 256
    node_hidden: int = 128
    attn_dim: int = 64
    input_scale: float = 1.0  # metres -> network units
    sigma_min: float = 0.005  # metres
    grid_cells: int = 4  # Social LSTM: cells per side of the pooling grid
    grid_size: float = 8.0  # Social LSTM: side of the square grid, metres, centred on the agent
    agent_frame: bool = False  # inputs in each pedestrian's own frame, outputs rotated back
    head: Literal["rollout", "modes"] = "rollout"  # the paper's rollout, or K modes at once
    modes: int = 20  # K, the modes head's anchored futures
    anchor_bins: int = 4  # speed bins of the anchors
    mode_hidden: int = 256
    mode_dropout: float = 0.0  # dropout on the modes head's hidden features (training only)
    most_likely: Literal["best", "top", "mean"] = "best"  # the modes head's most-likely future:
    # its deterministic output, the most probable mode, or the mixture's mean (chosen on val)
    heading_decay: float = HEADING_DECAY  # the agent frame's heading: weight kept by the old
    # average at each step (0: the last displacement alone)
    decoder: Literal["linear", "anchor"] = "linear"  # each mode's score and refinement: a
    # linear map of the agent's features, or one MLP of those features and the mode's anchor
    spread_m: float = 0.0  # the modes answered first: by probability, but skipping a mode whose
    # endpoint is within this of one already taken (0: by probability alone); chosen on val
    assign: Literal["mode", "anchor"] = "mode"  # training's winner: the refined mode closest to
    # the true future, or the mode whose anchor (unrefined) is (each mode keeps its own cell)
    neighbours: int = 0  # Social Attention's spatial edges: to each pedestrian's k nearest
    # neighbours only (0: to everyone, the paper's dense graph); chosen on val
    radius_m: float = 0.0  # ... and only to those within this distance (0: no limit)
    ellipse_scale: tuple[float, ...] = ()  # per future step, the factor on the sigmas of the
    # modes head's served Gaussian (empty: 1; one value: every step), chosen on val
    # (metrics.calibrating_scales)
    base: Literal["cv", "relax"] = "cv"  # the modes head's base future, which the anchors and
    # the deterministic output refine: constant velocity, or a walker faster than a speed v*
    # slowing toward it (relaxed_path; v* and its time constant fitted to the fold's training
    # futures and stored in the head's `relax` buffer)

    @classmethod
    def paper(cls) -> ModelConfig:
        """The authors' variant: absolute node positions, m/sqrt(D) score factor."""
        return cls(node_input="position", attention_scale="paper", residual=False)

    @property
    def edge_state(self) -> int:
        """Width of the edge and temporal-edge state; only Social Attention has one."""
        return self.edge_hidden if self.arch == "social-attention" else 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    def __post_init__(self) -> None:
        e = self.ellipse_scale  # plain floats whatever was given (a list once stored, one
        # number for every step, numpy values), so that the checkpoint loads weights-only
        scale = (float(e),) if isinstance(e, int | float) else tuple(float(x) for x in e)
        object.__setattr__(self, "ellipse_scale", scale)


@dataclass
class CrowdState:
    """Recurrent state of a crowd after some steps; an immutable value in practice."""

    node_h: Tensor  # (B, N, Hn)
    node_c: Tensor  # (B, N, Hn)
    temporal_h: Tensor  # (B, N, H)
    temporal_c: Tensor  # (B, N, H)
    edge_h: Tensor  # (B, N, N, H)
    edge_c: Tensor  # (B, N, N, H)
    pos: Tensor  # (B, N, 2) last position, metres
    vel: Tensor  # (B, N, 2) last displacement, metres per step
    present: Tensor  # (B, N) bool, present at the last step
    heading: Tensor  # (B, N, 2) average displacement, metres per step (see update_heading)
    edge_to: Tensor | None = None  # (B, N, K) long: with neighbourhoods (ModelConfig.neighbours)
    # the edge state is (B, N, K, H), slot j of v being the edge to agent edge_to[b, v, j]
    # (NO_EDGE: an empty slot); None: the dense layout (B, N, N, H), the edge to every agent

    @classmethod
    def empty(
        cls, cfg: ModelConfig, batch: int, agents: int, device: torch.device | str = "cpu"
    ) -> CrowdState:
        z = lambda *s: torch.zeros(*s, device=device)  # noqa: E731
        b, n, h, hn = batch, agents, cfg.edge_state, cfg.node_hidden
        sparse = cfg.neighbours > 0 and h > 0
        k = 0 if sparse else n  # a neighbourhood state starts with no edge slot at all
        return cls(
            z(b, n, hn), z(b, n, hn), z(b, n, h), z(b, n, h), z(b, n, k, h), z(b, n, k, h),
            z(b, n, 2), z(b, n, 2), torch.zeros(b, n, dtype=torch.bool, device=device),
            z(b, n, 2),
            torch.zeros(b, n, 0, dtype=torch.long, device=device) if sparse else None,
        )

    def _map(self, fn: Any) -> CrowdState:
        return CrowdState(**{f.name: None if (t := getattr(self, f.name)) is None else fn(t)  # type: ignore[arg-type]
                             for f in fields(self)})

    def clone(self) -> CrowdState:
        return self._map(lambda t: t.clone())

    def detach(self) -> CrowdState:
        return self._map(lambda t: t.detach())

    def to(self, *args: Any, **kwargs: Any) -> CrowdState:
        """Move or cast the floating-point tensors (presence stays bool)."""
        return self._map(lambda t: t.to(*args, **kwargs) if t.is_floating_point() else t)

    def take(self, index: Tensor, valid: Tensor) -> CrowdState:
        """Keep agents index (B, M) of each crowd, in that order; entries not `valid` (B, M) are
        absent in the result."""
        a = lambda t: _take_agents(t, index)  # noqa: E731
        if self.edge_to is None:
            eh, ec, to = _take_pairs(self.edge_h, index), _take_pairs(self.edge_c, index), None
        else:  # slots move with their agent; their neighbours are renumbered
            eh, ec = a(self.edge_h), a(self.edge_c)
            to = _renumber(a(self.edge_to), index, valid, self.pos.shape[1])
        return CrowdState(
            a(self.node_h), a(self.node_c), a(self.temporal_h), a(self.temporal_c), eh, ec,
            a(self.pos), a(self.vel), a(self.present) & valid, a(self.heading), to,
        )

    def crowd(self, b: int, n: int) -> CrowdState:
        """Crowd b alone (1, n, ...), its first n agents."""
        def cut(name: str, t: Tensor) -> Tensor:
            if name == "edge_to":
                t = t[b:b + 1, :n]
                return torch.where(t < n, t, torch.full_like(t, NO_EDGE))
            dense = name.startswith("edge") and self.edge_to is None
            return t[b:b + 1, :n, :n] if dense else t[b:b + 1, :n]
        return CrowdState(**{f.name: None if (t := getattr(self, f.name)) is None  # type: ignore[arg-type]
                             else cut(f.name, t) for f in fields(self)})

    @classmethod
    def cat(cls, states: list[CrowdState]) -> CrowdState:
        """Crowds of the same agent count side by side along the batch axis (neighbourhood
        states with fewer edge slots than the most get empty ones)."""
        if states[0].edge_to is not None:
            k = max(s.edge_to.shape[2] for s in states if s.edge_to is not None)
            states = [s.with_slots(k) for s in states]
        return cls(**{f.name: None if getattr(states[0], f.name) is None  # type: ignore[arg-type]
                      else torch.cat([getattr(s, f.name) for s in states])
                      for f in fields(cls)})

    def with_slots(self, k: int) -> CrowdState:
        """A neighbourhood state with at least k edge slots (the new ones empty)."""
        assert self.edge_to is not None
        extra = k - self.edge_to.shape[2]
        if extra <= 0:
            return self
        pad = lambda t: F.pad(t, (0, 0, 0, extra))  # noqa: E731
        to = F.pad(self.edge_to, (0, extra), value=NO_EDGE)
        return replace(self, edge_h=pad(self.edge_h), edge_c=pad(self.edge_c), edge_to=to)

    def repeat(self, k: int) -> CrowdState:
        """(B, ...) -> (B*K, ...), row b*K + j is copy j of crowd b."""
        return self._map(lambda t: t.repeat_interleave(k, dim=0))


def _take_agents(t: Tensor, index: Tensor) -> Tensor:
    """(B, N, ...) -> (B, M, ...) along the agent axis."""
    b, m = index.shape
    idx = index.view(b, m, *([1] * (t.dim() - 2))).expand(b, m, *t.shape[2:])
    return t.gather(1, idx)


def _renumber(to: Tensor, index: Tensor, valid: Tensor, agents: int) -> Tensor:
    """Slot neighbours to (B, M, K), numbered among `agents` old agents, renumbered after
    CrowdState.take(index, valid): a neighbour not kept, and every slot of an agent not valid,
    becomes NO_EDGE."""
    b, m = index.shape
    new = torch.arange(m, device=to.device).expand(b, m)
    where = torch.where(valid, index, torch.full_like(index, agents))  # invalid: a spare column
    inv = torch.full((b, agents + 1), NO_EDGE, dtype=torch.long, device=to.device)
    inv.scatter_(1, where, new)
    inv[:, agents] = NO_EDGE
    out = inv.gather(1, to.clamp(max=agents).reshape(b, -1)).view_as(to)
    return torch.where(valid[..., None], out, torch.full_like(out, NO_EDGE))


def _take_pairs(t: Tensor, index: Tensor) -> Tensor:
    """(B, N, N, ...) -> (B, M, M, ...) along both agent axes."""
    b, m = index.shape
    rows = _take_agents(t, index)  # (B, M, N, ...)
    idx = index.view(b, 1, m, *([1] * (t.dim() - 3))).expand(b, m, m, *t.shape[3:])
    return rows.gather(2, idx)


@dataclass
class StepOutput:
    """Bivariate Gaussian over each agent's next position, and the attention used."""

    mean: Tensor  # (B, N, 2) metres, absolute
    sigma: Tensor  # (B, N, 2) metres
    rho: Tensor  # (B, N)
    attention: Tensor  # (B, N, N) weights of v over u; rows sum to 1 over present neighbours
    present: Tensor  # (B, N) bool: agents this output is valid for

    def take(self, index: Tensor, valid: Tensor) -> StepOutput:
        """Keep agents index (B, M), as CrowdState.take."""
        return StepOutput(
            _take_agents(self.mean, index), _take_agents(self.sigma, index),
            _take_agents(self.rho, index), _take_pairs(self.attention, index),
            _take_agents(self.present, index) & valid,
        )


class LSTMCell(nn.Module):
    """A plain LSTM cell as one matmul; the cell state c is kept in fp32 under bf16 autocast."""

    def __init__(self, inp: int, hidden: int) -> None:
        super().__init__()
        self.linear = nn.Linear(inp + hidden, 4 * hidden)

    def forward(self, x: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
        gates = self.linear(torch.cat([x, h.to(x.dtype)], -1))  # (..., 4H), bf16 under autocast
        i, f, g, o = gates.chunk(4, -1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)  # c stays fp32
        return (torch.sigmoid(o) * torch.tanh(c)).to(gates.dtype), c


class EdgeRNN(nn.Module):
    """e = ReLU(Linear 2->E)(x); h = LSTM(H)(e). Shared by all edges of one kind."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.embed = nn.Linear(2, cfg.embed)
        self.cell = LSTMCell(cfg.embed, cfg.edge_hidden)

    def forward(self, x: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
        return self.cell(F.relu(self.embed(x)), h, c)


class Attention(nn.Module):
    """score(v, u) = scale * <W1 h_vv, W2 h_vu>, softmax over v's present neighbours."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.w1 = nn.Linear(cfg.edge_hidden, cfg.attn_dim, bias=False)
        self.w2 = nn.Linear(cfg.edge_hidden, cfg.attn_dim, bias=False)
        self.paper_scale = cfg.attention_scale == "paper"
        self.inv_sqrt_d = 1.0 / math.sqrt(cfg.attn_dim)

    def forward(self, h_vv: Tensor, h_vu: Tensor, pair: Tensor) -> tuple[Tensor, Tensor]:
        """h_vv (B, N, H), h_vu (B, N, N, H), pair (B, N, N) -> H_v (B, N, H), w (B, N, N)."""
        q = self.w1(h_vv)  # (B, N, D)
        k = self.w2(h_vu)  # (B, N, N, D)
        score = _full(torch.einsum("bvd,bvud->bvu", q, k)) * self.inv_sqrt_d  # (B, N, N)
        if self.paper_scale:
            score = score * pair.sum(-1, keepdim=True)  # m = number of v's spatial edges
        score = score.masked_fill(~pair, NEG)
        w = torch.softmax(score, dim=-1) * pair  # (B, N, N); all zero for a lone agent
        agg = torch.einsum("bvu,bvuh->bvh", w.to(h_vu.dtype), h_vu)  # (B, N, H)
        return agg, w


class NodeRNN(nn.Module):
    """e_v = ReLU(Linear 2->E)(x_v), a_v = ReLU(Linear 2H->E)([h_vv; H_v]), h_v = LSTM(Hn)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.embed = nn.Linear(2, cfg.embed)
        self.embed_edges = nn.Linear(2 * cfg.edge_hidden, cfg.embed)
        self.cell = LSTMCell(2 * cfg.embed, cfg.node_hidden)
        self.head = nn.Linear(cfg.node_hidden, 5)

    def forward(
        self, x: Tensor, h_vv: Tensor, agg: Tensor, h: Tensor, c: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        e = F.relu(self.embed(x))  # (B, N, E)
        a = F.relu(self.embed_edges(torch.cat([h_vv, agg.to(h_vv.dtype)], -1)))  # (B, N, E)
        h, c = self.cell(torch.cat([e, a], -1), h, c)  # (B, N, Hn)
        return _full(self.head(h)), h, c  # (B, N, 5)


@dataclass
class Modes:
    """K futures of each agent, all at once: a probability, and per step a mean and Gaussian;
    with a deterministic most-likely future."""

    logits: Tensor  # (B, K, N) the modes' scores
    prob: Tensor  # (B, K, N) softmax of the scores over K
    mean: Tensor  # (B, K, S, N, 2) metres
    sigma: Tensor  # (B, K, S, N, 2) metres
    rho: Tensor  # (B, K, S, N)
    best: Tensor  # (B, S, N, 2) metres, the deterministic output
    anchor: Tensor  # (B, K, S, N, 2) metres, the unrefined anchors (constant velocity + centres)

    def by_probability(self) -> Modes:
        """The same modes, each agent's most probable first."""
        return self._reorder(self.prob.argsort(stable=True, dim=1, descending=True))

    def spread(self, radius: float) -> Modes:
        """The same modes, most probable first, except that a mode whose endpoint lies within
        radius metres of a more probable one taken before it goes after every mode taken (in
        probability order among themselves): the first k are k distinct futures."""
        m = self.by_probability()
        if radius <= 0:
            return m
        end = m.mean[:, :, -1]  # (B, K, N, 2)
        b, k, n, _ = end.shape
        taken = torch.zeros(b, k, n, dtype=torch.bool, device=end.device)
        for i in range(k):  # greedy, over all agents at once
            d = (end - end[:, i:i + 1]).norm(dim=-1)  # (B, K, N)
            near = (d < radius) & taken
            taken[:, i] = ~near.any(1)
        rank = torch.arange(k, device=end.device)[None, :, None] + k * (~taken).long()
        order = rank.argsort(dim=1, stable=True)  # (B, K, N) taken first, then the rest
        return m._reorder(order)

    def _reorder(self, order: Tensor) -> Modes:
        b, k, s, n, _ = self.mean.shape
        per_step = order[:, :, None, :].expand(b, k, s, n)
        xy = per_step[..., None].expand(b, k, s, n, 2)
        return Modes(self.logits.gather(1, order), self.prob.gather(1, order),
                     self.mean.gather(1, xy), self.sigma.gather(1, xy),
                     self.rho.gather(1, per_step), self.best, self.anchor.gather(1, xy))

    def most_likely(self, which: str) -> Tensor:
        """(B, S, N, 2): the deterministic output ("best"), the most probable mode ("top"), or
        the probability-weighted mean of the modes ("mean")."""
        if which == "best":
            return self.best
        if which == "mean":
            return (self.prob[:, :, None, :, None] * self.mean).sum(1)
        return self.by_probability().mean[:, 0]

    def gaussian_about(self, centre: Tensor, scale: Sequence[float] = ()
                       ) -> tuple[Tensor, Tensor]:
        """One Gaussian per step about centre (B, S, N, 2): the mixture's second moment about it,
        sum_k p_k (Sigma_k + (mu_k - centre)(mu_k - centre)^T), as sigma (B, S, N, 2), rho
        (B, S, N), each step's sigmas times its scale (ModelConfig.ellipse_scale; empty: 1).
        Its ellipses hold the spread between the modes as well as within them."""
        p = self.prob[:, :, None, :]  # (B, K, 1, N)
        d = self.mean - centre[:, None]  # (B, K, S, N, 2)
        sx, sy = self.sigma[..., 0], self.sigma[..., 1]
        vxx = (p * (sx**2 + d[..., 0] ** 2)).sum(1)  # (B, S, N)
        vyy = (p * (sy**2 + d[..., 1] ** 2)).sum(1)
        vxy = (p * (self.rho * sx * sy + d[..., 0] * d[..., 1])).sum(1)
        sigma = torch.stack([vxx, vyy], -1).sqrt()
        rho = (vxy / (sigma[..., 0] * sigma[..., 1])).clamp(-0.99, 0.99)
        if len(scale):
            sigma = sigma * torch.tensor(scale, dtype=sigma.dtype, device=sigma.device)[
                None, :, None, None]
        return sigma, rho


class ModesHead(nn.Module):
    """From the present node state: K anchored futures refined, scored, with a Gaussian per
    step, and a deterministic future; computed in the agent frame, returned in the world.

    Anchors (speed bins of K residual futures over the base future, constant velocity or
    relaxed_path, in the agent frame, from the fold's training windows) are buffers, and so is
    the relaxation: the checkpoint carries them."""

    anchor_edges: Tensor  # (bins + 1,) metres per step
    anchor_centres: Tensor  # (bins, K, S, 2) metres, agent frame
    relax: Tensor  # (2,) v* metres per step, tau steps (base "relax" only)

    def __init__(self, cfg: ModelConfig, horizon: int = 12) -> None:
        super().__init__()
        k, s, hid = cfg.modes, horizon, cfg.mode_hidden
        self.k, self.s = k, s
        self.mlp = nn.Sequential(nn.Linear(cfg.node_hidden + 3, hid), nn.ReLU(),
                                 nn.Linear(hid, hid), nn.ReLU())
        self.dropout = cfg.mode_dropout
        self.decoder = cfg.decoder
        if cfg.decoder == "anchor":  # [features, anchor] -> per step dx, dy, log sx, log sy, rho;
            self.mode_mlp = nn.Sequential(nn.Linear(hid + s * 2, hid), nn.ReLU())  # and a score
            self.score = nn.Linear(hid, 1)
            self.refine = nn.Linear(hid, s * 5)
        else:
            self.score = nn.Linear(hid, k)
            self.refine = nn.Linear(hid, k * s * 5)  # per mode and step, the same five
        self.deterministic = nn.Linear(hid, s * 2)
        fresh = [self.refine, self.deterministic]
        if self.decoder == "anchor":
            fresh.append(self.score)
        for lin in fresh:  # a fresh head: the anchors (evenly scored, by the MLP), and CV
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)
        with torch.no_grad():  # sigmas start at 0.3 m
            self.refine.bias.view(-1, s, 5)[..., 2:4] = math.log(0.3)
        if cfg.base == "relax":  # (v* metres per step, time constant in steps)
            self.register_buffer("relax", torch.tensor([math.inf, 1.0]))
        self.relaxed = cfg.base == "relax"
        self.register_buffer("anchor_edges", torch.zeros(cfg.anchor_bins + 1))
        self.register_buffer("anchor_centres", torch.zeros(cfg.anchor_bins, k, s, 2))
        self.sigma_min = cfg.sigma_min

    def set_anchors(self, edges: Tensor, centres: Tensor) -> None:
        """edges (bins+1,) metres per step, centres (bins, K, S, 2) metres in the agent frame."""
        self.anchor_edges.copy_(edges)
        self.anchor_centres.copy_(centres)

    def base(self, own: Tensor) -> Tensor:
        """The base future (B, N, S, 2) in the agent frame from the last displacement own."""
        return relaxed_path(own, self.s, self.relax if self.relaxed else None)

    def forward(self, state: CrowdState, frame: Frame, scale: float) -> Modes:
        b, n, _ = state.pos.shape
        k, s = self.k, self.s
        own = frame.into(state.vel)  # (B, N, 2) metres per step, agent frame
        speed = state.vel.norm(dim=-1)  # (B, N)
        x = torch.cat([state.node_h, own * scale, speed[..., None] * scale], -1)
        z = F.dropout(self.mlp(x), self.dropout, self.training)  # (B, N, hid)
        bins = torch.bucketize(speed.contiguous(), self.anchor_edges[1:-1].contiguous())
        anchors = self.anchor_centres[bins]  # (B, N, K, S, 2)
        if self.decoder == "anchor":
            za = torch.cat([z[:, :, None].expand(b, n, k, z.shape[-1]),
                            anchors.flatten(-2).to(z.dtype) * scale], -1)  # (B, N, K, hid + 2S)
            h = self.mode_mlp(za)
            logits = _full(self.score(h))[..., 0]  # (B, N, K)
            r = _full(self.refine(h)).view(b, n, k, s, 5)
        else:
            logits = _full(self.score(z))  # (B, N, K)
            r = _full(self.refine(z)).view(b, n, k, s, 5)
        path = self.base(own)  # (B, N, S, 2) constant velocity (or relaxed), agent frame
        mean_a = path[:, :, None] + anchors + r[..., :2] / scale  # (B, N, K, S, 2)
        sigma_a = torch.exp(r[..., 2:4].clamp(-12, 6)) / scale + self.sigma_min
        rho_a = 0.99 * torch.tanh(r[..., 4])  # (B, N, K, S)
        best_a = path + _full(self.deterministic(z)).view(b, n, s, 2) / scale  # (B, N, S, 2)
        pos = state.pos[:, :, None, None]  # (B, N, 1, 1, 2)
        mean = pos + frame.out_of(mean_a)
        anchor = pos + frame.out_of(path[:, :, None] + anchors)
        sigma, rho = frame.gaussian_out_of(sigma_a, rho_a)
        best = state.pos[:, :, None] + frame.out_of(best_a)  # (B, N, S, 2)
        m = state.present.to(mean.dtype)
        mean, best = mean * m[:, :, None, None, None], best * m[:, :, None, None]
        anchor = anchor * m[:, :, None, None, None]
        return Modes(  # agents last: (B, K, [S,] N, ...)
            logits.permute(0, 2, 1), torch.softmax(logits, -1).permute(0, 2, 1),
            mean.permute(0, 2, 3, 1, 4), sigma.permute(0, 2, 3, 1, 4), rho.permute(0, 2, 3, 1),
            best.permute(0, 2, 1, 3), anchor.permute(0, 2, 3, 1, 4))


class CrowdModel(nn.Module):
    """What every architecture shares: a `step` over one 0.4 s observation of a crowd, and
    observing a window and rolling out from it on top of that step (or, with the modes head,
    predicting K futures at once from the present)."""

    cfg: ModelConfig
    modes_head: ModesHead | None  # set by each architecture

    def modes(self, state: CrowdState) -> Modes:
        """K futures of every agent from the state at the present (the modes head)."""
        if self.modes_head is None:
            raise ValueError("this model has the rollout head; it predicts no modes")
        frame = (Frame.of(state.heading) if self.cfg.agent_frame
                 else Frame.world(state.heading.shape[:2], state.heading.device))
        return self.modes_head(state, frame, self.cfg.input_scale)

    def initial_state(
        self, batch: int, agents: int, device: torch.device | str | None = None
    ) -> CrowdState:
        dev = device if device is not None else next(self.parameters()).device
        return CrowdState.empty(self.cfg, batch, agents, dev)

    def step(
        self, state: CrowdState, pos: Tensor, present: Tensor
    ) -> tuple[CrowdState, StepOutput]:
        """Observe positions (B, N, 2) metres of the agents `present` (B, N)."""
        raise NotImplementedError

    def observe(self, positions: Tensor, present: Tensor) -> tuple[CrowdState, StepOutput]:
        """Step through (B, T, N, 2) observations from an empty state; the last output."""
        b, t, n, _ = positions.shape
        state = self.initial_state(b, n, positions.device).to(positions.dtype)
        out: StepOutput | None = None
        for i in range(t):
            state, out = self.step(state, positions[:, i], present[:, i])
        assert out is not None
        return state, out

    def rollout(
        self,
        state: CrowdState,
        out: StepOutput,
        steps: int = 12,
        samples: int = 0,
        generator: torch.Generator | None = None,
        sampling: Literal["marginal", "feedback"] = "marginal",
    ) -> Rollout:
        """Roll `steps` steps ahead from the last observation's output.

        samples=0: most-likely (feed back the mean), tensors (B, S, N, ...).
        samples=K: K futures per crowd, tensors (B, K, S, N, ...). "marginal" draws them from
        each step's Gaussian along the most-likely rollout, one standard-normal draw per future
        shared by its steps (the model is trained to predict those per-horizon Gaussians);
        "feedback" feeds each sample back as the next input (the paper's inference).
        """
        if samples and sampling == "marginal":
            return self.rollout(state, out, steps).sample(samples, generator)
        b, n = out.present.shape
        k = max(samples, 1)
        if samples:
            state = state.repeat(k)
            out = StepOutput(*(t.repeat_interleave(k, 0) for t in (
                out.mean, out.sigma, out.rho, out.attention, out.present)))
        present = out.present
        pts, means, sigmas, rhos, attn = [], [], [], [], []
        for i in range(steps):
            p = sample_gaussian(out, generator) if samples else out.mean
            p = p * present[..., None]
            pts.append(p)
            means.append(out.mean)
            sigmas.append(out.sigma)
            rhos.append(out.rho)
            attn.append(out.attention)
            if i + 1 < steps:
                state, out = self.step(state, p, present)
        shape = (b, k, steps, n) if samples else (b, steps, n)

        def stack(xs: list[Tensor]) -> Tensor:
            t = torch.stack(xs, 1)  # (B*K, S, N, ...)
            return t.reshape(*shape, *t.shape[3:])

        return Rollout(stack(pts), stack(means), stack(sigmas), stack(rhos), stack(attn))



def relaxed_path(own: Tensor, steps: int, relax: Tensor | None = None) -> Tensor:
    """Future displacements (..., S, 2) from the last one own (..., 2) metres per step, along
    own: constant velocity, k * own at step k; or with relax = (v*, tau), a walker faster than
    v* slowing toward it, speed v* + (v - v*) exp(-k / tau) at step k (slower walkers keep
    theirs). Both turn with own, so the head stays rotation-equivariant."""
    k = torch.arange(1, steps + 1, device=own.device, dtype=own.dtype)  # (S,)
    if relax is None:
        return k[:, None] * own[..., None, :]
    v_star, tau = relax[0].to(own.dtype), relax[1].to(own.dtype)
    speed = own.norm(dim=-1, keepdim=True)  # (..., 1)
    step_speed = torch.where(speed > v_star, v_star + (speed - v_star) * torch.exp(-k / tau),
                             speed)  # (..., S)
    ratio = step_speed.cumsum(-1) / speed.clamp(min=1e-9)  # (..., S) distance over speed
    return ratio[..., None] * own[..., None, :]


def motion(state: CrowdState, pos: Tensor, present: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Positions (B, N, 2) zeroed where absent, agents continuing from the state (B, N), and
    their last displacement (B, N, 2) metres per step (zero for newcomers)."""
    pos = torch.where(present[..., None], pos, torch.zeros_like(pos))
    keep = present & state.present
    vel = torch.where(keep[..., None], pos - state.pos, torch.zeros_like(pos))
    return pos, keep, vel


# The agent frame: origin at the pedestrian, x along its heading. The heading is an exponential
# average of its displacements (ModelConfig.heading_decay: by default half the weight on the
# latest step; 0, the latest alone), a vector that turns with the scene, so that everything
# computed in the frame is rotation-equivariant by construction.
# A pedestrian that has not moved more than STILL_M per step on average has no heading: it
# hears its neighbours by distance only, and its outputs stay in the world frame.
STILL_M = 1e-4  # metres per step


def update_heading(prev: Tensor, vel: Tensor, keep: Tensor, decay: float = HEADING_DECAY
                   ) -> Tensor:
    """The average displacement (B, N, 2) after this step's vel; newcomers start afresh."""
    return torch.where(keep[..., None], decay * prev + (1 - decay) * vel, vel)


@dataclass
class Frame:
    """Each agent's frame: cos and sin (B, N) of its heading, and whether it has one."""

    cos: Tensor
    sin: Tensor
    has: Tensor  # (B, N) bool

    @classmethod
    def world(cls, shape: torch.Size, device: torch.device) -> Frame:
        """The world frame for every agent (no rotation)."""
        return cls(torch.ones(shape, device=device), torch.zeros(shape, device=device),
                   torch.ones(shape, dtype=torch.bool, device=device))

    @classmethod
    def of(cls, heading: Tensor) -> Frame:
        norm = heading.norm(dim=-1)  # (B, N)
        has = norm > STILL_M
        safe = torch.where(has, norm, torch.ones_like(norm))
        one, zero = torch.ones_like(norm), torch.zeros_like(norm)
        return cls(torch.where(has, heading[..., 0] / safe, one),
                   torch.where(has, heading[..., 1] / safe, zero), has)

    def into(self, x: Tensor) -> Tensor:
        """World vectors (B, N, ..., 2) into each agent's frame (for the edges (B, N, N, 2) of
        agent v, v's frame); an agent without heading gets (length, 0)."""
        flat = torch.stack([x.norm(dim=-1), torch.zeros_like(x[..., 0])], -1)
        return torch.where(_like(self.has, x)[..., None], self._rotate(x, -1.0), flat)

    def out_of(self, x: Tensor) -> Tensor:
        """Vectors (B, N, ..., 2) in each agent's frame back to the world."""
        return self._rotate(x, 1.0)

    def gaussian_out_of(self, sigma: Tensor, rho: Tensor) -> tuple[Tensor, Tensor]:
        """A Gaussian's sigma (B, N, ..., 2), rho (B, N, ...) in the agent frame, in the world."""
        c, s = _like(self.cos, sigma), _like(self.sin, sigma)
        sx, sy = sigma[..., 0], sigma[..., 1]
        cxy = rho * sx * sy
        vxx = c * c * sx * sx - 2 * c * s * cxy + s * s * sy * sy
        vyy = s * s * sx * sx + 2 * c * s * cxy + c * c * sy * sy
        vxy = c * s * (sx * sx - sy * sy) + (c * c - s * s) * cxy
        wx, wy = vxx.clamp(min=1e-12).sqrt(), vyy.clamp(min=1e-12).sqrt()
        return torch.stack([wx, wy], -1), (vxy / (wx * wy)).clamp(-0.99, 0.99)

    def _rotate(self, x: Tensor, sign: float) -> Tensor:
        """x (B, N, ..., 2) turned by sign times each agent's heading angle."""
        c, s = _like(self.cos, x), sign * _like(self.sin, x)
        return torch.stack([c * x[..., 0] - s * x[..., 1], s * x[..., 0] + c * x[..., 1]], -1)


def _like(t: Tensor, x: Tensor) -> Tensor:
    """A per-agent t (B, N) with trailing axes to broadcast against x (B, N, ..., 2)[..., 0]."""
    while t.dim() < x.dim() - 1:
        t = t[..., None]
    return t


def gaussian_head(
    cfg: ModelConfig, out: Tensor, pos: Tensor, vel: Tensor, present: Tensor,
    frame: Frame | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """The 5 head outputs (B, N, 5) -> next-position mean (B, N, 2) metres, sigma, rho; with a
    frame, the outputs are in each agent's frame and are rotated back."""
    s = cfg.input_scale
    if cfg.residual:  # predict the change from the last velocity
        base = pos + vel
    elif cfg.node_input == "velocity":  # predict the displacement
        base = pos
    else:  # the paper: predict the absolute position
        base = torch.zeros_like(pos)
    delta = out[..., :2] / s
    sigma = torch.exp(out[..., 2:4].clamp(-12, 6)) / s + cfg.sigma_min
    rho = 0.99 * torch.tanh(out[..., 4])
    if frame is not None:
        delta = frame.out_of(delta)
        sigma, rho = frame.gaussian_out_of(sigma, rho)
    mean = (base + delta) * present[..., None]  # (B, N, 2)
    return mean, sigma, rho


def start_at_constant_velocity(cfg: ModelConfig, head: nn.Linear) -> None:
    """With the residual head, a fresh model predicts exactly constant velocity."""
    if cfg.residual:
        with torch.no_grad():
            head.weight[:2].zero_()
            head.bias[:2].zero_()


class SocialAttention(CrowdModel):
    """The whole model: one `step` advances a crowd by one 0.4 s observation."""

    def __init__(self, cfg: ModelConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or ModelConfig()
        if cfg.arch != "social-attention":
            raise ValueError(f"SocialAttention built with arch {cfg.arch!r}")
        self.spatial = EdgeRNN(cfg)
        self.temporal = EdgeRNN(cfg)
        self.attention = Attention(cfg)
        self.node = NodeRNN(cfg)
        start_at_constant_velocity(cfg, self.node.head)
        self.modes_head = ModesHead(cfg) if cfg.head == "modes" else None

    def step(
        self, state: CrowdState, pos: Tensor, present: Tensor
    ) -> tuple[CrowdState, StepOutput]:
        """Observe positions (B, N, 2) metres of the agents `present` (B, N)."""
        cfg, s = self.cfg, self.cfg.input_scale
        b, n, _ = pos.shape
        pos, keep, vel = motion(state, pos, present)  # keep: continuing agents keep their state
        heading = update_heading(state.heading, vel, keep, cfg.heading_decay)
        frame = Frame.of(heading) if cfg.agent_frame else None
        eye = torch.eye(n, dtype=torch.bool, device=pos.device)
        pair = present[:, :, None] & present[:, None, :] & ~eye  # (B, N, N)
        if cfg.neighbours > 0:
            edge_h, edge_c, edge_to, pair_k = self._neighbourhood_edges(
                state, pos, keep, pair, frame)
        else:
            edge_h, edge_c = self._dense_edges(state, pos, keep, present, eye, frame)
            edge_to, pair_k = None, pair

        # temporal edgeRNN
        m = present[..., None].float()  # (B, N, 1)
        km = keep[..., None].float()
        own = frame.into(vel) if frame is not None else vel  # (B, N, 2)
        th, tc = self.temporal(own * s, state.temporal_h * km, state.temporal_c * km)  # (B, N, H)
        th, tc = th * m, tc * m

        # attention (over v's neighbourhood slots, or over all pairs) and nodeRNN
        agg, w = self.attention(th, edge_h, pair_k)  # (B, N, H), (B, N, K or N)
        if edge_to is not None:  # the weights by neighbour (B, N, N), as the dense model gives
            w = torch.zeros_like(pair, dtype=w.dtype).scatter_add_(
                2, edge_to.clamp(max=n - 1), w)
        x_v = own if cfg.node_input == "velocity" else pos
        out, nh, nc = self.node(x_v * s, th, agg, state.node_h * km, state.node_c * km)
        nh, nc = nh * m, nc * m

        mean, sigma, rho = gaussian_head(cfg, out, pos, vel, present, frame)
        new = CrowdState(nh, nc, th, tc, edge_h, edge_c, pos, vel, present, heading, edge_to)
        return new, StepOutput(mean, sigma, rho, w, present)

    def _dense_edges(self, state: CrowdState, pos: Tensor, keep: Tensor, present: Tensor,
                     eye: Tensor, frame: Frame | None) -> tuple[Tensor, Tensor]:
        """The spatial edgeRNN over all (v, u) (B, N, N, H); pairs that were not both present
        restart from zero. Non-pair entries carry values that no attention weight ever reads."""
        rel = (pos[:, None, :, :] - pos[:, :, None, :]) * self.cfg.input_scale  # pos_u - pos_v
        rel = frame.into(rel) if frame is not None else rel  # (B, N, N, 2) in v's frame
        eh, ec = state.edge_h, state.edge_c  # (B, N, N, H)
        if not (torch.equal(keep, present) and torch.equal(keep, state.present)):
            kp = (keep[:, :, None] & keep[:, None, :] & ~eye)[..., None]  # (B, N, N, 1)
            eh, ec = eh * kp, ec * kp  # (when nobody came or went, every read pair continues)
        return self.spatial(rel, eh, ec)

    def _neighbourhood_edges(self, state: CrowdState, pos: Tensor, keep: Tensor, pair: Tensor,
                             frame: Frame | None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The spatial edgeRNN over each v's K = min(k, N - 1) nearest neighbours within the
        radius: state (B, N, K, H) twice, the slots' neighbours (B, N, K) in agent order
        (NO_EDGE last), and which slots hold one (B, N, K). An edge whose pair was in the
        previous step's neighbourhood (so both were present then) continues; a new one starts
        from zero."""
        cfg = self.cfg
        b, n, _ = pos.shape
        k = min(cfg.neighbours, max(n - 1, 0))
        d2 = (pos[:, None, :, :] - pos[:, :, None, :]).pow(2).sum(-1)  # (B, N, N)
        near = pair if cfg.radius_m <= 0 else pair & (d2 <= cfg.radius_m**2)
        d2 = d2.masked_fill(~near, math.inf)
        dist, nbr = d2.topk(k, dim=-1, largest=False)  # (B, N, K)
        nbr = torch.where(dist.isfinite(), nbr, torch.full_like(nbr, NO_EDGE)).sort(-1).values
        valid = nbr < NO_EDGE
        at = nbr.clamp(max=n - 1)
        pos_u = pos.gather(1, at.reshape(b, n * k, 1).expand(b, n * k, 2)).view(b, n, k, 2)
        rel = (pos_u - pos[:, :, None, :]) * cfg.input_scale  # (B, N, K, 2) pos_u - pos_v
        rel = frame.into(rel) if frame is not None else rel
        old = state.edge_to  # (B, N, K') in the present numbering, any order
        assert old is not None, "a neighbourhood model got a dense state"
        hsize = state.edge_h.shape[-1]
        if old.shape[2] == 0:
            eh = ec = pos.new_zeros(b, n, k, hsize)
        else:
            old_sorted, perm = old.sort(-1)
            i = torch.searchsorted(old_sorted, nbr).clamp(max=old.shape[2] - 1)  # (B, N, K)
            found = (old_sorted.gather(2, i) == nbr) & valid & keep[:, :, None]
            src = perm.gather(2, i)[..., None].expand(b, n, k, hsize)
            f = found[..., None].to(state.edge_h.dtype)
            eh, ec = state.edge_h.gather(2, src) * f, state.edge_c.gather(2, src) * f
        edge_h, edge_c = self.spatial(rel, eh, ec)
        return edge_h, edge_c, nbr, valid


@dataclass
class Rollout:
    """Future positions and the Gaussians they came from, per step."""

    positions: Tensor  # (B, [K,] S, N, 2) metres: means, or samples
    mean: Tensor  # (B, [K,] S, N, 2)
    sigma: Tensor  # (B, [K,] S, N, 2)
    rho: Tensor  # (B, [K,] S, N)
    attention: Tensor  # (B, [K,] S, N, N)

    def sample(self, k: int, generator: torch.Generator | None = None) -> Rollout:
        """K futures (B, K, S, N, 2) from this most-likely rollout's per-step Gaussians, one
        standard-normal draw per future and agent shared by all its steps."""
        b, s, n, _ = self.mean.shape
        z = torch.randn(b, k, 1, n, 2, generator=generator, device=self.mean.device,
                        dtype=_full(self.mean).dtype)
        e = lambda t: t[:, None].expand(b, k, *t.shape[1:])  # noqa: E731
        mean, sigma, rho = e(_full(self.mean)), e(_full(self.sigma)), e(_full(self.rho))
        pts = draw_gaussian(mean, sigma, rho, z.expand(b, k, s, n, 2))
        return Rollout(pts, mean, sigma, rho, e(self.attention))


def draw_gaussian(mean: Tensor, sigma: Tensor, rho: Tensor, z: Tensor) -> Tensor:
    """Bivariate Gaussian draws (..., 2) from standard-normal z (..., 2)."""
    sx, sy = sigma.unbind(-1)
    x = mean[..., 0] + sx * z[..., 0]
    y = mean[..., 1] + sy * (rho * z[..., 0] + torch.sqrt(1 - rho**2) * z[..., 1])
    return torch.stack([x, y], -1)


def sample_gaussian(out: StepOutput, generator: torch.Generator | None = None) -> Tensor:
    """One draw (B, N, 2) metres from each agent's bivariate Gaussian."""
    z = torch.randn(out.mean.shape, generator=generator, device=out.mean.device)
    return draw_gaussian(out.mean, out.sigma, out.rho, z)


def gaussian_nll(target: Tensor, mean: Tensor, sigma: Tensor, rho: Tensor) -> Tensor:
    """Negative log-likelihood (nats) of target (..., 2) under the bivariate Gaussian."""
    target, mean, sigma, rho = target.float(), mean.float(), sigma.float(), rho.float()
    d = (target - mean) / sigma  # (..., 2)
    one_m = 1 - rho**2
    z = d[..., 0] ** 2 + d[..., 1] ** 2 - 2 * rho * d[..., 0] * d[..., 1]
    log_norm = torch.log(2 * math.pi * sigma[..., 0] * sigma[..., 1]) + 0.5 * torch.log(one_m)
    return z / (2 * one_m) + log_norm
