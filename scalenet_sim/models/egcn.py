"""The edge-enhanced graph convolution (EGCN) of SCALE-Net, eqs. 6–8."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

__all__ = [
    "EGCN",
    "attention_from_rows",
    "channel_columns",
    "edge_attention",
    "normalize_attention",
    "receiver_rows",
    "stacked_edge_attention",
]


def receiver_rows(edges_norm: torch.Tensor) -> torch.Tensor:
    """``P[..., i, l, k] = Ê[..., l, i, k]`` as a contiguous ``[..., N, N, 4]`` tensor.

    Row i of P (viewed as ``N × 4N``) collects vehicle i's entries in every row l of Ê: the
    operand of eq. 6's product. One copy, shared by every layer (they share Ê).
    """
    return edges_norm.transpose(-3, -2).contiguous()


def attention_from_rows(rows: torch.Tensor, w_att: torch.Tensor) -> torch.Tensor:
    """Eq. 6 from :func:`receiver_rows` ``P`` (``[..., N, N, 4]``): ``[..., N, N]`` logits A.

    - for ``f = f_att ≤ 4``: ``Q = P (I ⊗ W_att)`` (``[..., N, N·f]``) and ``A = Q Qᵀ``
      (``2·N²·4f + 2·N³·f`` FLOPs);
    - for ``f > 4`` through the 4×4 Gram matrix ``G = W Wᵀ``: ``A = (P (I ⊗ G)) Pᵀ``
      (``2·N²·16 + 8·N³``), exact because ``Ê_l W Wᵀ Ê_lᵀ = Ê_l G Ê_lᵀ``.

    Both products run on contiguous operands (``Pᵀ`` and ``Qᵀ`` as transposed views, which the
    GEMM reads in place), so the layer's cost is the products themselves.
    """
    n = rows.shape[-3]
    lead = rows.shape[:-3]
    if w_att.shape[1] <= 4:
        q = torch.matmul(rows, w_att).reshape(*lead, n, n * w_att.shape[1])
        return q @ q.transpose(-1, -2)
    gram = w_att @ w_att.transpose(0, 1)
    pg = torch.matmul(rows, gram).reshape(*lead, n, n * 4)
    return pg @ rows.reshape(*lead, n, n * 4).transpose(-1, -2)


def edge_attention(edges_norm: torch.Tensor, w_att: torch.Tensor) -> torch.Tensor:
    """Eq. 6: ``A = Σ_l Ê_l W_att W_attᵀ Ê_lᵀ`` with ``Ê_l = Ê[l, :, :]`` (an N×4 matrix).

    Written as a single matrix product instead of a loop over l (:func:`attention_from_rows`):
    ``Q[i, (l, a)] = Σ_k Ê[l, i, k] W[k, a]`` stacks every ``Ê_l W`` side by side into an
    ``N × N·f`` matrix and ``A = Q Qᵀ``; for ``f > 4`` the same sum is taken through the 4×4 Gram
    matrix ``W Wᵀ``.

    Args:
        edges_norm: ``[..., N, N, 4]`` normalised edge features Ê.
        w_att: ``[4, f_att]`` attention weights.

    Returns:
        ``[..., N, N]`` the (symmetric) attention logits A.
    """
    return attention_from_rows(receiver_rows(edges_norm), w_att)


def stacked_edge_attention(
    edges_norm: torch.Tensor, w_atts: Sequence[torch.Tensor]
) -> torch.Tensor:
    """Eq. 6 for several layers at once (they share Ê).

    :func:`receiver_rows` once, then each layer's products (:func:`attention_from_rows`).

    Args:
        edges_norm: ``[..., N, N, 4]`` Ê.
        w_atts: the L ``[4, f_att]`` attention weights.

    Returns:
        ``[L, ..., N, N]`` the attention logits A of each layer.
    """
    rows = receiver_rows(edges_norm)
    return torch.stack([attention_from_rows(rows, w) for w in w_atts])


def channel_columns(edges_norm: torch.Tensor) -> torch.Tensor:
    """``C[..., l, k·N + i] = Ê[..., l, i, k]``: Ê's four channels side by side, ``[..., N, 4N]``.

    The operand of eq. 8 with one weight matrix per channel (``EGCN(separate_channels=True)``).
    """
    n = edges_norm.shape[-2]
    return edges_norm.movedim(-1, -2).reshape(*edges_norm.shape[:-3], n, 4 * n)


def _denominator(attention: torch.Tensor, guard: float, eps: float) -> torch.Tensor:
    """Eq. 7's guarded row sums ``[..., N, 1]`` (see :func:`normalize_attention`)."""
    row = attention.sum(dim=-1, keepdim=True)
    floor = guard * attention.abs().sum(dim=-1, keepdim=True) + eps
    sign = torch.where(row < 0, -1.0, 1.0).to(attention.dtype)
    return torch.where(row.abs() >= floor, row, sign * floor)


def normalize_attention(
    attention: torch.Tensor, valid: torch.Tensor, guard: float = 1e-2, eps: float = 1e-6
) -> torch.Tensor:
    """Eq. 7: ``Ã[i, j] = A[i, j] / Σ_l A[i, l]``, guarded against vanishing row sums.

    A's entries can be negative, so a row sum can come arbitrarily close to 0. The denominator is
    kept away from zero, with its sign, by ``|d| ≥ guard · Σ_l |A[i, l]| + eps``: where the row
    sum is healthy this is eq. 7 exactly; near a cancellation ``|Ã[i, j]| ≤ 1 / guard``. Rows of
    invalid vehicles are 0. No NaN or inf can come out for finite input.

    Args:
        attention: ``[..., N, N]`` A from :func:`edge_attention`.
        valid: ``[..., N]`` bool.
        guard: relative floor of the denominator (0 disables it; ``eps`` still applies).
        eps: absolute floor of the denominator.
    """
    denominator = _denominator(attention, guard, eps)
    return torch.where(valid[..., :, None], attention / denominator, 0.0)


class EGCN(nn.Module):
    """One edge-enhanced graph convolution layer (eqs. 6–8).

    ``H' = tanh(Σ_k A_adj[:, :, k] H W_gcn)`` with ``A_adj = Ê ⊙ Ã`` (Ã broadcast over the 4 edge
    channels). Because ``W_gcn`` is shared by the channels, ``Σ_k A_adj[:, :, k] = Ã ⊙ Σ_k Ê_k``,
    so the layer costs one attention product (eq. 6) and one aggregation product.

    Args:
        in_features: ``f_gcn^{l-1}`` (5 for the first layer: the node features of eq. 1).
        out_features: ``f_gcn^l``.
        attention_filters: ``f_att``, the columns of ``W_att``.
        guard: relative denominator floor of eq. 7, see :func:`normalize_attention`.
        separate_channels: not in the paper — each edge channel k gets its own ``W_gcn^k``:
            ``H' = tanh(Σ_k A_adj[:, :, k] H W_gcn^k)``, so what a channel says about a pair
            (e.g. a signed Δx: ahead or behind) is not summed away with the other channels
            before the product. ``w_gcn`` is then ``[f_in, 4·f_out]``, channel k's block in
            columns ``k·f_out … (k+1)·f_out``; the aggregation is one product four times as wide.
        relations: not in the paper — R > 0 relation types (an R-GCN-style layer): each pair's
            message goes through the weight of its relation, ``H' = tanh(diag(1/d) Σ_r
            (A ⊙ R_r) H W_gcn^r)`` with eq. 6's logits A, eq. 7's row sums d and the caller's
            relation adjacencies ``R_r`` (e.g. ``Σ_k Ê`` restricted to the pairs of relation r,
            see ``ScaleNetConfig.relations``), given to :meth:`forward` as ``columns``
            ``[..., N, R·N]``. ``w_gcn`` is ``[f_in, R·f_out]``. Not combinable with
            ``separate_channels``.
        relative: with ``relations``, relations ``0 … R−2`` carry the neighbour's state minus
            the receiver's, ``(H_j − H_i) W_gcn^r``, and the last (the self relation) ``H_i``
            itself — messages as a car-following model reads its neighbours (gaps and closing
            speeds), not as positions in the ego frame.
        attention: False (with ``relations``; an ablation, not the paper) drops eqs. 6–7:
            each relation's adjacency ``R_r`` weighs its messages as given (no ``W_att``, no
            row normalisation): ``H' = tanh(Σ_r R_r H W_gcn^r)``.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        attention_filters: int,
        guard: float = 1e-2,
        separate_channels: bool = False,
        relations: int = 0,
        relative: bool = False,
        attention: bool = True,
    ) -> None:
        super().__init__()
        if min(in_features, out_features, attention_filters) < 1:
            raise ValueError(
                "EGCN sizes must be positive; got in_features="
                f"{in_features}, out_features={out_features}, attention_filters={attention_filters}"
            )
        if not attention and relations < 1:
            raise ValueError(f"an EGCN without attention needs relations ≥ 1; got {relations}")
        if relative and relations < 2:
            raise ValueError(f"EGCN relative messages need relations ≥ 2; got {relations}")
        if relations < 0 or (relations and separate_channels):
            raise ValueError(
                f"EGCN relations must be 0 or a positive count, and 0 with separate_channels; "
                f"got relations={relations}, separate_channels={separate_channels}"
            )
        self.in_features = in_features
        self.out_features = out_features
        self.attention_filters = attention_filters
        self.guard = guard
        self.separate_channels = separate_channels
        self.relations = relations
        self.relative = relative
        self.use_attention = attention
        #: weight blocks of W_gcn: 1 (the paper's), 4 (one per channel) or R (one per relation)
        self.blocks = 4 if separate_channels else max(relations, 1)
        self._wide = separate_channels or relations > 0  # eq. 8 through _blocks
        self.w_gcn = nn.Parameter(torch.empty(in_features, self.blocks * out_features))
        if attention:
            self.w_att = nn.Parameter(torch.empty(4, attention_filters))
        else:  # nothing to learn for eq. 6
            self.register_parameter("w_att", None)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Glorot-uniform initialisation of both weight matrices."""
        nn.init.xavier_uniform_(self.w_gcn)
        if self.w_att is not None:
            # W_att W_attᵀ enters A quadratically: scale so that Gram entries start near 1/4.
            bound = 2.0 * math.sqrt(3.0 / (4 * self.attention_filters))
            nn.init.uniform_(self.w_att, 0.0, bound)

    def adjacency(
        self,
        edges_norm: torch.Tensor,
        valid: torch.Tensor,
        attention: torch.Tensor | None = None,
        channel_sum: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``Σ_k A_adj[:, :, k] = Ã ⊙ Σ_k Ê[:, :, k]`` — the weighted adjacency of eqs. 6–7.

        Args:
            edges_norm: ``[..., N, N, 4]``.
            valid: ``[..., N]`` bool.
            attention: precomputed logits A of this layer (eq. 6), if any.
            channel_sum: precomputed ``Ê.sum(-1)``, if any (it is the same for every layer).

        Returns:
            ``[..., N, N]``.
        """
        if attention is None:
            attention = edge_attention(edges_norm, self.w_att)
        if channel_sum is None:
            channel_sum = edges_norm.sum(dim=-1)
        return normalize_attention(attention, valid, self.guard) * channel_sum

    def forward(
        self,
        hidden: torch.Tensor,
        edges_norm: torch.Tensor | None,
        valid: torch.Tensor,
        attention: torch.Tensor | None = None,
        channel_sum: torch.Tensor | None = None,
        columns: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Eq. 8 for one layer.

        Args:
            hidden: ``[..., N, f_in]`` H^{l-1}.
            edges_norm: ``[..., N, N, 4]`` Ê (may be None when ``attention`` and
                ``channel_sum`` are given).
            valid: ``[..., N]`` bool; invalid rows of the output are 0.
            attention: optionally this layer's precomputed eq. 6 logits ``[..., N, N]``.
            channel_sum: optionally the precomputed ``Ê.sum(-1)``.
            columns: the blocks' adjacencies side by side, ``[..., N, B·N]`` (``channel_sum``
                is then not used): with ``separate_channels`` optionally the precomputed
                :func:`channel_columns` of Ê; with ``relations`` required, block r holding
                relation r's adjacency ``R_r``.

        Returns:
            ``[..., N, f_out]`` H^l.
        """
        if self._wide:
            if columns is None:
                if self.relations:
                    raise ValueError("an EGCN with relations needs their adjacencies (columns)")
                if edges_norm is None:
                    raise ValueError("EGCN.forward needs edges_norm unless attention and columns")
                columns = channel_columns(edges_norm)
            if attention is None and self.use_attention:
                if edges_norm is None:
                    raise ValueError("EGCN.forward needs edges_norm unless attention is given")
                attention = edge_attention(edges_norm, self.w_att)
            return self._blocks(hidden, valid, attention if self.use_attention else None, columns)
        if attention is None or channel_sum is None:
            if edges_norm is None:
                raise ValueError("EGCN.forward needs edges_norm unless attention and channel_sum")
            if attention is None:
                attention = edge_attention(edges_norm, self.w_att)
            if channel_sum is None:
                channel_sum = edges_norm.sum(dim=-1)
        # Ã ⊙ ΣÊ = diag(1/d) (A ⊙ ΣÊ): the row scaling of eq. 7 is applied to the N × f_out
        # product instead of the N × N adjacency (rows of invalid vehicles scaled by 0).
        weighted = attention * channel_sum
        scale = torch.where(
            valid[..., :, None], 1.0 / _denominator(attention, self.guard, 1e-6), 0.0
        )
        # Multiply in the cheaper order: the N×N product on the narrower side.
        if self.out_features <= self.in_features:
            out = weighted @ (hidden @ self.w_gcn)
        else:
            out = (weighted @ hidden) @ self.w_gcn
        return torch.tanh(out * scale) * valid[..., None]

    def _blocks(
        self,
        hidden: torch.Tensor,
        valid: torch.Tensor,
        attention: torch.Tensor | None,
        columns: torch.Tensor,
    ) -> torch.Tensor:
        """Eq. 8 with one ``W_gcn`` block per adjacency: ``[A ⊙ C_0 … A ⊙ C_B-1] · [H W^0; …]``.

        ``attention`` None: no eqs. 6–7 (the blocks' adjacencies as given, no row scaling).
        """
        n, blocks = hidden.shape[-2], self.blocks
        lead = columns.shape[:-2]
        weighted = columns.view(*lead, n, blocks, n)
        if attention is not None:
            weighted = attention[..., :, None, :] * weighted
        projected = (hidden @ self.w_gcn).view(*hidden.shape[:-1], blocks, self.out_features)
        stacked = projected.transpose(-3, -2).reshape(
            *hidden.shape[:-2], blocks * n, self.out_features
        )
        out = weighted.view(*lead, n, blocks * n) @ stacked
        if self.relative:  # Σ_j w_ij (H_j − H_i) W = Σ_j w_ij H_j W − (Σ_j w_ij) H_i W
            row = weighted[..., :-1, :].sum(dim=-1)  # [..., N, B−1]
            out = out - (row[..., None] * projected[..., :-1, :]).sum(dim=-2)
        if attention is None:
            return torch.tanh(out) * valid[..., None]
        scale = torch.where(
            valid[..., :, None], 1.0 / _denominator(attention, self.guard, 1e-6), 0.0
        )
        return torch.tanh(out * scale) * valid[..., None]

    def propagation_flops(self, n: int) -> int:
        """FLOPs of eq. 8's products for one graph of ``n`` nodes (attention excluded)."""
        if self._wide:
            wide = self.blocks * self.out_features
            return 2 * n * self.in_features * wide + 2 * n * self.blocks * n * self.out_features
        narrow = min(self.in_features, self.out_features)
        return 2 * n * self.in_features * self.out_features + 2 * n * n * narrow

    def flops(self, n: int, graphs: int = 1) -> int:
        """Matrix-product FLOPs (2 per multiply-add) of one call on ``graphs`` graphs of n nodes."""
        f = self.attention_filters
        once = 0
        if not self.use_attention:
            return graphs * self.propagation_flops(n)
        if f <= 4:
            attention = 2 * n * n * 4 * f + 2 * n**3 * f
        else:  # the Gram matrix W Wᵀ once per call, then P·G and (P·G)·Pᵀ per graph
            once = 2 * 16 * f
            attention = 2 * n * n * 16 + 8 * n**3
        return once + graphs * (attention + self.propagation_flops(n))
