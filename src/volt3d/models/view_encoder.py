"""The 2D-view encoder of the paper (Sec. 3.2): view attention over the M views, with DiView for EVolT.

Shapes, once: B objects, M views, N volume queries, d width, H heads (d_k = d / H), L blocks.

The encoder takes the initial view embeddings X_0 (B, M, d) and stacks L post-norm blocks
(Eqs. 1-5)::

    X_l = MH-DEAtt(X_{l-1}, X_0);  X^_l = Norm(X_l + X_{l-1});  X_l = Norm(FFN(X^_l) + X^_l)

VolT uses plain multi-head self-attention in place of MH-DEAtt. There is no positional encoding, so
the encoder is permutation-equivariant over the views and anything pooled from it is invariant.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, *, dropout_p: float = 0.0,
              need_weights: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Attn(Q, K, V) = softmax(Q K^T / sqrt(d_k)) V (Eq. 8), per head.

    q: (B, H, N, d_k), k and v: (B, H, M, d_k) -> (B, H, N, d_k); with ``need_weights`` also the
    scores S (B, H, N, M) before dropout, whose rows sum to 1.

    Written out as two batched matmuls rather than ``F.scaled_dot_product_attention``: with N ≤ 64
    volume queries and M ≤ a few dozen views the (N, M) matrix is tiny, and on CPU the flash kernel's
    backward took 5-7x as long as this (``benchmarks/README.md``, profile of a training step).
    """
    scores = torch.softmax((q @ k.transpose(-2, -1)) * (1.0 / math.sqrt(q.shape[-1])), dim=-1)
    out = F.dropout(scores, p=dropout_p, training=dropout_p > 0) @ v
    return out, (scores if need_weights else None)


class MultiHeadAttention(nn.Module):
    """cat(A^1, ..., A^H) W with A^h = Attn(Y W_Q^h, X W_K^h, X W_V^h).

    This is VolT's view attention (Y = X), the decoder's MH-VolAttn (Y = X = volume tokens, Eq. 16)
    and its MH-ViewVolAttn (Y = volume tokens, X = X_L, Eq. 17); W, W_vol ∈ R^{H·d_k × d}.

    y: (B, N, d) queries, x: (B, M, d) keys and values -> (B, N, d); with ``need_weights``, also the
    scores (B, H, N, M).
    """

    def __init__(self, *, d: int, heads: int, dropout: float = 0.0):
        super().__init__()
        if d % heads:
            raise ValueError(f"width d={d} must be divisible by the number of heads H={heads}")
        self.heads, self.dropout = heads, dropout
        self.q_proj = nn.Linear(d, d)
        self.kv_proj = nn.Linear(d, 2 * d)
        self.out_proj = nn.Linear(d, d)

    def heads_output(self, y: torch.Tensor, x: torch.Tensor, need_weights: bool
                     ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """A = cat(A^1, ..., A^H): (B, N, H·d_k), before the output projection."""
        B, N, d = y.shape
        q = self.q_proj(y).view(B, N, self.heads, -1).transpose(1, 2)
        k, v = self.kv_proj(x).view(B, x.shape[1], 2, self.heads, -1).permute(2, 0, 3, 1, 4)
        a, scores = attention(q, k, v, dropout_p=self.dropout if self.training else 0.0,
                              need_weights=need_weights)
        return a.transpose(1, 2).reshape(B, N, d), scores

    def forward(self, y: torch.Tensor, x: torch.Tensor, need_weights: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        a, scores = self.heads_output(y, x, need_weights)
        return self.out_proj(a), scores


class DiViewAttention(MultiHeadAttention):
    """MH-DEAtt of the paper (Sec. 3.2, Eqs. 6-8): multi-head view attention whose output is
    concatenated with the initial view embeddings X_0 before the output projection
    W_view ∈ R^{(H·d_k + d) × d} (DiView). No positional encoding: the result does not
    depend on the order of the M views.

    x, x0: (B, M, d) -> (B, M, d); with need_weights, also the scores (B, H, M, M).
    """

    def __init__(self, *, d: int, heads: int, dropout: float = 0.0):
        super().__init__(d=d, heads=heads, dropout=dropout)
        self.out_proj = nn.Linear(d + d, d)  # W_view: the DiView skip adds d input rows (L·d² in all)

    def forward(self, x: torch.Tensor, x0: torch.Tensor, need_weights: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        a, scores = self.heads_output(x, x, need_weights)
        return self.out_proj(torch.cat([a, x0], dim=-1)), scores


class FeedForward(nn.Sequential):
    """Position-wise FFN (Eq. 4): Linear(d, d_ff) -> ReLU -> dropout -> Linear(d_ff, d)."""

    def __init__(self, *, d: int, d_ff: int, dropout: float = 0.0):
        super().__init__(nn.Linear(d, d_ff), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(d_ff, d))


class EncoderBlock(nn.Module):
    """One post-norm view-encoder block (Eqs. 2-5), with MH-DEAtt (``diview``) or plain MHA (VolT).

    ``norm_first`` is a departure from the paper, off by default: the pre-norm block
    X^ = X + Att(Norm(X)), X' = X^ + FFN(Norm(X^)), with a final Norm after the last block
    (:class:`ViewEncoder`); its residual path is the identity, which keeps gradients at every depth
    (``docs/recipe.md`` measures what it changes). DiView still concatenates the raw X_0.

    x, x0: (B, M, d) -> (B, M, d), and the view-attention scores (B, H, M, M) if asked.
    """

    def __init__(self, *, d: int, heads: int, d_ff: int, dropout: float = 0.0, diview: bool = False,
                 norm_first: bool = False):
        super().__init__()
        self.diview, self.norm_first = diview, norm_first
        attn_cls = DiViewAttention if diview else MultiHeadAttention
        self.attn = attn_cls(d=d, heads=heads, dropout=dropout)
        self.norm1 = nn.LayerNorm(d)
        self.ffn = FeedForward(d=d, d_ff=d_ff, dropout=dropout)
        self.norm2 = nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, x0: torch.Tensor, need_weights: bool = False
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        if self.norm_first:
            h = self.norm1(x)
            a, scores = self.attn(h, x0 if self.diview else h, need_weights)
            x = x + self.drop(a)
            return x + self.drop(self.ffn(self.norm2(x))), scores
        a, scores = self.attn(x, x0 if self.diview else x, need_weights)
        x = self.norm1(x + self.drop(a))
        x = self.norm2(x + self.drop(self.ffn(x)))
        return x, scores


class ViewEncoder(nn.Module):
    """The 2D-view encoder: L blocks over the views, no positional encoding (DETR's encoder, Sec. 3.2).

    x0: (B, M, d) -> X_L (B, M, d), and the list of L score tensors (B, H, M, M) if asked.
    """

    def __init__(self, *, d: int, heads: int, d_ff: int, layers: int, dropout: float = 0.0,
                 diview: bool = False, norm_first: bool = False):
        super().__init__()
        self.blocks = nn.ModuleList(
            EncoderBlock(d=d, heads=heads, d_ff=d_ff, dropout=dropout, diview=diview, norm_first=norm_first)
            for _ in range(layers))
        self.final_norm = nn.LayerNorm(d) if norm_first else nn.Identity()

    def forward(self, x0: torch.Tensor, need_weights: bool = False
                ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        x, all_scores = x0, []
        for block in self.blocks:
            x, scores = block(x, x0, need_weights)
            if need_weights:
                all_scores.append(scores)
        return self.final_norm(x), all_scores
