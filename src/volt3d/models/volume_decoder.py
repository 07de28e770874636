"""The 3D-volume decoder of the paper (Sec. 3.3): volume queries, MH-VolAttn, MH-ViewVolAttn, head, stitching.

Shapes, once: B objects, M views, N volume queries (N = g³ sub-volumes of side s = 32 / g), d width,
H heads, L blocks.

The 32³ grid is split into N sub-volumes; sub-volume n = (i·g + j)·g + k covers voxels
[i·s:(i+1)·s, j·s:(j+1)·s, k·s:(k+1)·s] of the [x, y, z] grid. Each has a learned query y^n and a
positional encoding; L post-norm blocks (Eqs. 9-15)::

    Y_0 = [y^1; ...; y^N] + E^pos
    Y^_l = Norm(MH-VolAttn(Y_{l-1}) + Y_{l-1})
    Y~_l = Norm(MH-ViewVolAttn(Y^_l, X_L) + Y^_l)
    Y_l  = Norm(FFN(Y~_l) + Y~_l)

and a linear head maps each output token to the s³ logits of its sub-volume, which are stitched
back into (B, 32, 32, 32).
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn

from volt3d.models.view_encoder import FeedForward, MultiHeadAttention

GRID = 32


def grid_side(num_queries: int, grid: int = GRID) -> int:
    """g such that N = g³ sub-volumes tile a grid³ volume; ValueError if N does not."""
    g = round(num_queries ** (1 / 3))
    if g ** 3 != num_queries or grid % g:
        valid = [c ** 3 for c in range(1, grid + 1) if grid % c == 0]
        raise ValueError(f"num_queries must be a cube g³ with g dividing {grid}: one of {valid}; "
                         f"found {num_queries}")
    return g


def sinusoidal_grid_encoding(g: int, d: int) -> torch.Tensor:
    """E^pos (g³, d): sine/cosine of each sub-volume's (i, j, k), d/3 channels per axis (zeros pad d).

    Fixed rather than learned: a learned E^pos added once to learned queries would be one learned
    table again; the sinusoids give neighbouring sub-volumes similar codes from the start.
    """
    n_freq = d // 6
    freqs = 1.0 / (10000.0 ** (torch.arange(n_freq, dtype=torch.float64) / max(n_freq, 1)))
    idx = torch.stack(torch.meshgrid(*[torch.arange(g, dtype=torch.float64)] * 3, indexing="ij"), -1)
    angles = idx.reshape(-1, 3, 1) * freqs  # (N, 3, n_freq)
    enc = torch.cat([angles.sin(), angles.cos()], dim=-1).reshape(g ** 3, -1)
    return torch.cat([enc, enc.new_zeros(g ** 3, d - enc.shape[1])], dim=1).float()


def stitch(blocks: torch.Tensor, grid: int = GRID) -> torch.Tensor:
    """(B, N, s³) sub-volumes, each ordered [x, y, z] within itself -> (B, grid, grid, grid).

    Query n = (i·g + j)·g + k lands on block (i, j, k) (see the module docstring).
    """
    B, N, V = blocks.shape
    g, s = grid_side(N, grid), grid // grid_side(N, grid)
    if V != s ** 3:
        raise ValueError(f"stitch: {N} sub-volumes of a {grid}³ grid need {s ** 3} voxels each, found {V}")
    return blocks.reshape(B, g, g, g, s, s, s).permute(0, 1, 4, 2, 5, 3, 6).reshape(B, grid, grid, grid)


class DecoderBlock(nn.Module):
    """One post-norm volume-decoder block (Eqs. 10-15): MH-VolAttn, MH-ViewVolAttn, FFN.

    y: (B, N, d), x: (B, M, d) -> (B, N, d), and the view-volume scores (B, H, N, M) if asked.
    """

    def __init__(self, *, d: int, heads: int, d_ff: int, dropout: float = 0.0, norm_first: bool = False):
        super().__init__()
        self.norm_first = norm_first  # the pre-norm departure of view_encoder.EncoderBlock, off by default
        self.vol_attn = MultiHeadAttention(d=d, heads=heads, dropout=dropout)
        self.norm1 = nn.LayerNorm(d)
        self.view_vol_attn = MultiHeadAttention(d=d, heads=heads, dropout=dropout)
        self.norm2 = nn.LayerNorm(d)
        self.ffn = FeedForward(d=d, d_ff=d_ff, dropout=dropout)
        self.norm3 = nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)

    def forward(self, y: torch.Tensor, x: torch.Tensor, need_weights: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        if self.norm_first:
            h = self.norm1(y)
            y = y + self.drop(self.vol_attn(h, h)[0])
            a, scores = self.view_vol_attn(self.norm2(y), x, need_weights)
            y = y + self.drop(a)
            return y + self.drop(self.ffn(self.norm3(y))), scores
        y = self.norm1(y + self.drop(self.vol_attn(y, y)[0]))
        a, scores = self.view_vol_attn(y, x, need_weights)
        y = self.norm2(y + self.drop(a))
        y = self.norm3(y + self.drop(self.ffn(y)))
        return y, scores


class VolumeDecoder(nn.Module):
    """N learned volume queries + E^pos through L decoder blocks, attending to the encoded views X_L.

    x: (B, M, d) -> Y_L (B, N, d), and the L view-volume score tensors (B, H, N, M) if asked.

    ``query_pos``: True adds the fixed E^pos (the paper's Y_0, the default); False leaves the learned
    queries alone, a departure offered only to measure what E^pos buys.
    """

    def __init__(self, *, d: int, heads: int, d_ff: int, layers: int, num_queries: int, dropout: float = 0.0,
                 norm_first: bool = False, query_pos: bool = True):
        super().__init__()
        g = grid_side(num_queries)
        self.queries = nn.Parameter(torch.randn(num_queries, d) * 0.02)
        pos = sinusoidal_grid_encoding(g, d) if query_pos else torch.zeros(num_queries, d)
        self.register_buffer("pos", pos, persistent=False)
        self.blocks = nn.ModuleList(
            DecoderBlock(d=d, heads=heads, d_ff=d_ff, dropout=dropout, norm_first=norm_first)
            for _ in range(layers))
        self.final_norm = nn.LayerNorm(d) if norm_first else nn.Identity()

    def forward(self, x: torch.Tensor, need_weights: bool = False) -> tuple[torch.Tensor, list[torch.Tensor]]:
        y = (self.queries + self.pos).expand(x.shape[0], -1, -1)
        all_scores = []
        for block in self.blocks:
            y, scores = block(y, x, need_weights)
            if need_weights:
                all_scores.append(scores)
        return self.final_norm(y), all_scores


class VolumeHead(nn.Module):
    """The linear function shared by the N tokens: Y_L (B, N, d) -> s³ logits each -> (B, 32, 32, 32).

    The bias starts at logit(occupancy_prior): most voxels are empty (3.9 % and 5.4 % occupied in the two
    real sample objects), so the first steps fit the shapes instead of spending themselves pushing every
    logit from 0 (p = 0.5, BCE ≈ 0.69) down to the prior.

    ``hidden`` > 0 puts a hidden layer of that width and a GELU before the output layer: a departure
    from the paper's linear head, offered only to measure whether the head's capacity limits learning.
    """

    def __init__(self, *, d: int, num_queries: int, occupancy_prior: float = 0.05, grid: int = GRID,
                 hidden: int = 0):
        super().__init__()
        if not 0.0 < occupancy_prior < 1.0:
            raise ValueError(f"occupancy_prior must be in (0, 1), found {occupancy_prior}")
        if hidden < 0:
            raise ValueError(f"head hidden width must be >= 0, found {hidden}")
        self.grid = grid
        s = grid // grid_side(num_queries, grid)
        self.hidden = nn.Sequential(nn.Linear(d, hidden), nn.GELU()) if hidden else nn.Identity()
        self.proj = nn.Linear(hidden or d, s ** 3)
        nn.init.constant_(self.proj.bias, math.log(occupancy_prior / (1.0 - occupancy_prior)))

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        return stitch(self.proj(self.hidden(y)), self.grid)
