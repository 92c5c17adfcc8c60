"""LW-DETR's `transformer`: two-stage query selection with one encoder head per group, then the decoder.

Every memory token is a proposal box (its pixel centre, size 0.05); each group's head refines the proposals
and scores them, and the top `num_queries` boxes (by max class logit) become, detached, the references of
that group's queries. The content queries are the learned `query_feat`; the learned `refpoint_embed` is a
re-parametrised delta on the selected boxes (identity at its zero init).
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from model.config import ModelConfig
from model.decoder import Decoder
from model.deformable_attention import MSDeformAttn
from model.heads import MLP, reparam_boxes

PROPOSAL_MARGIN = 0.01


def encoder_proposals(
    spatial_shapes: list[tuple[int, int]], size: float, dtype: torch.dtype, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """(S, 4) cxcywh proposals, one per token (size doubling per level), and their (S, 1) validity.

    Proposals touching the outer 1 % of the image are invalid (LW-DETR); they only occur at inputs wider or
    taller than 800 px. Built from Python ints, so it folds to a constant in an exported graph.
    """
    proposals = []
    for level, (h, w) in enumerate(spatial_shapes):
        ys = (torch.arange(h, dtype=dtype, device=device) + 0.5) / h
        xs = (torch.arange(w, dtype=dtype, device=device) + 0.5) / w
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        wh = torch.full((h * w, 2), size * 2.0**level, dtype=dtype, device=device)
        proposals.append(torch.cat([grid_x.reshape(-1, 1), grid_y.reshape(-1, 1), wh], -1))
    boxes = torch.cat(proposals, 0)
    valid = ((boxes > PROPOSAL_MARGIN) & (boxes < 1.0 - PROPOSAL_MARGIN)).all(-1, keepdim=True)
    return boxes.masked_fill(~valid, 0.0), valid


class Transformer(nn.Module):
    """Keys: `decoder.*`; per group g `enc_output.g`, `enc_output_norm.g`, `enc_out_{class,bbox}_embed.g`."""

    def __init__(self, config: ModelConfig, class_head: nn.Linear, box_head: MLP) -> None:
        super().__init__()
        dim = config.decoder.hidden_dim
        self.num_queries = config.num_queries
        self.proposal_size = config.two_stage_proposal_size
        self.decoder = Decoder(config.decoder)
        self.enc_output = nn.ModuleList(nn.Linear(dim, dim) for _ in range(config.group_detr))
        self.enc_output_norm = nn.ModuleList(nn.LayerNorm(dim) for _ in range(config.group_detr))
        self._reset_parameters()
        # Deep copies, as LW-DETR: every group's encoder heads start equal to the final heads.
        self.enc_out_class_embed = nn.ModuleList(copy.deepcopy(class_head) for _ in range(config.group_detr))
        self.enc_out_bbox_embed = nn.ModuleList(copy.deepcopy(box_head) for _ in range(config.group_detr))

    def _reset_parameters(self) -> None:
        for parameter in self.parameters():
            if parameter.dim() > 1:
                nn.init.xavier_uniform_(parameter)
        for module in self.modules():
            if isinstance(module, MSDeformAttn):
                module.reset_parameters()

    def select_queries(
        self, memory: torch.Tensor, spatial_shapes: list[tuple[int, int]], num_groups: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per group: top-k proposals. Returns detached boxes (B, G*k, 4) and the encoder outputs for the
        loss: logits (B, G*k, C) recomputed on the gathered memory and undetached boxes (B, G*k, 4)."""
        proposals, valid = encoder_proposals(spatial_shapes, self.proposal_size, memory.dtype, memory.device)
        memory = memory.masked_fill(~valid[None], 0.0)
        tokens = sum(h * w for h, w in spatial_shapes)
        if tokens < self.num_queries:
            raise ValueError(
                f"the input gives {tokens} feature tokens ({spatial_shapes}), fewer than num_queries="
                f"{self.num_queries}; use a larger input (e.g. 192x256)"
            )
        topk = self.num_queries
        boxes, logits = [], []
        batch_proposals = proposals[None].expand(memory.shape[0], -1, -1)
        # Only the k selected tokens reach the loss (the scores just rank), so with autograd on, all h*w
        # tokens are scored without a graph and the row-wise projection is recomputed, with gradient, on the
        # selected ones: the same values and gradients without a backward pass over h*w rows x 13 groups.
        tracing = torch.jit.is_tracing() or torch.onnx.is_in_onnx_export()
        recompute = torch.is_grad_enabled() and not tracing
        if recompute:
            # (B, G*k) group-major, gathered in one op; all groups' heads then run as batched products.
            ranked = self._rank_all_groups(memory, num_groups, topk).transpose(0, 1).flatten(1)
            gathered = torch.gather(memory, 1, ranked[..., None].expand(-1, -1, memory.shape[-1]))
            anchors = torch.gather(batch_proposals, 1, ranked[..., None].expand(-1, -1, 4))
            deltas, enc_logits = self._heads_all_groups(gathered, num_groups)
            enc_boxes = reparam_boxes(deltas, anchors)
            return enc_boxes.detach(), enc_logits, enc_boxes
        for group in range(num_groups):
            features = self._project(group, memory)
            scores = self.enc_out_class_embed[group](features)
            index = torch.topk(scores.max(-1)[0], topk, dim=1)[1]
            selected = torch.gather(features, 1, index[..., None].expand(-1, -1, features.shape[-1]))
            # The box head is row-wise, so it runs on the k selected tokens only (not on all h*w).
            anchors = torch.gather(batch_proposals, 1, index[..., None].expand(-1, -1, 4))
            boxes.append(reparam_boxes(self.enc_out_bbox_embed[group](selected), anchors))
            logits.append(self.enc_out_class_embed[group](selected))
        enc_boxes = torch.cat(boxes, 1)
        return enc_boxes.detach(), torch.cat(logits, 1), enc_boxes

    @torch.no_grad()
    def _rank_all_groups(self, memory: torch.Tensor, num_groups: int, topk: int) -> torch.Tensor:
        """(G, B, k) indices of each group's top-k tokens by max class logit, all groups in three batched
        products instead of 3 x G small ones (training only: the scores just rank, so no graph is kept).

        The LayerNorm's affine is folded into the class head: (n * gamma + beta) W^T + b
        = n (W diag gamma)^T + (W beta + b), so the normalised (G, B*S, C) tokens are touched once.
        """
        batch, tokens, dim = memory.shape
        groups = range(num_groups)
        weight = torch.stack([self.enc_output[g].weight for g in groups]).transpose(1, 2)
        bias = torch.stack([self.enc_output[g].bias for g in groups])[:, None]
        flat = memory.reshape(1, batch * tokens, dim).expand(num_groups, -1, -1)
        normed = F.layer_norm(torch.baddbmm(bias, flat, weight), (dim,), eps=self.enc_output_norm[0].eps)
        gamma = torch.stack([self.enc_output_norm[g].weight for g in groups])
        beta = torch.stack([self.enc_output_norm[g].bias for g in groups])
        class_weight = torch.stack([self.enc_out_class_embed[g].weight for g in groups])
        class_bias = torch.stack([self.enc_out_class_embed[g].bias for g in groups])
        folded_bias = class_bias + torch.bmm(class_weight, beta[..., None]).squeeze(-1)
        scores = torch.baddbmm(folded_bias[:, None], normed, (class_weight * gamma[:, None]).transpose(1, 2))
        best = scores.max(-1)[0].view(num_groups, batch, tokens)
        return torch.topk(best, topk, dim=2)[1]

    def _heads_all_groups(self, selected: torch.Tensor, num_groups: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, G*k, C) selected tokens, group-major -> box deltas (B, G*k, 4) and logits (B, G*k, classes).

        Each group's projection, LayerNorm, box MLP and class head on its own k tokens, as one batched
        product per layer over the stacked weights: the same values and gradients as 13 x 6 small ones.
        """
        batch, total, dim = selected.shape
        groups = range(num_groups)
        x = selected.view(batch, num_groups, total // num_groups, dim).transpose(0, 1).flatten(1, 2)

        def linear(modules: list[nn.Linear], inputs: torch.Tensor) -> torch.Tensor:
            weight = torch.stack([m.weight for m in modules]).transpose(1, 2)
            return torch.baddbmm(torch.stack([m.bias for m in modules])[:, None], inputs, weight)

        norms = [self.enc_output_norm[g] for g in groups]
        x = F.layer_norm(linear([self.enc_output[g] for g in groups], x), (dim,), eps=norms[0].eps)
        x = (
            x * torch.stack([n.weight for n in norms])[:, None]
            + torch.stack([n.bias for n in norms])[:, None]
        )
        logits = linear([self.enc_out_class_embed[g] for g in groups], x)
        hidden = x
        depth = len(self.enc_out_bbox_embed[0].layers)
        for index in range(depth):
            hidden = linear([self.enc_out_bbox_embed[g].layers[index] for g in groups], hidden)
            if index < depth - 1:
                hidden = torch.relu(hidden)

        def ungroup(y: torch.Tensor) -> torch.Tensor:
            return (
                y.view(num_groups, batch, total // num_groups, -1).transpose(0, 1).reshape(batch, total, -1)
            )

        return ungroup(hidden), ungroup(logits)

    def _project(self, group: int, tokens: torch.Tensor) -> torch.Tensor:
        """The row-wise memory -> proposal-feature map of one group: LayerNorm(Linear(tokens))."""
        return self.enc_output_norm[group](self.enc_output[group](tokens))

    def forward(
        self,
        memory: torch.Tensor,
        spatial_shapes: list[tuple[int, int]],
        query_feat: torch.Tensor,
        refpoint_embed: torch.Tensor,
        num_groups: int,
    ) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor]:
        """memory (B, S, C); query_feat (G*k, C) and refpoint_embed (G*k, 4) for the groups in use.

        Returns hs (L tensors (B, G*k, C)), the reference boxes (B, G*k, 4), encoder logits and boxes.
        """
        batch = memory.shape[0]
        selected, enc_logits, enc_boxes = self.select_queries(memory, spatial_shapes, num_groups)
        references = reparam_boxes(refpoint_embed[None].expand(batch, -1, -1), selected)
        tgt = query_feat[None].expand(batch, -1, -1)
        hs = self.decoder(tgt, references, memory, spatial_shapes, num_groups)
        return hs, references, enc_logits, enc_boxes
