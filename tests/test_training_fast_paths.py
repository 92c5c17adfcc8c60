"""The training step's batched paths against straightforward references: same values, same gradients.

The two-stage selection ranks all groups' tokens in batched products with the LayerNorm folded into the
class head, and the decoder's group-separated self-attention views the groups as batch entries instead of
chunking and concatenating them; both must give what the plain per-group computation gives.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from model.config import tiny
from model.heads import reparam_boxes
from model.tinydetr_pose import build_model
from model.two_stage import encoder_proposals

GROUPS, QUERIES, SIDE = 3, 10, 8  # 128 x 128 input: an 8 x 8 token grid


def _model():
    torch.manual_seed(0)
    model = build_model(tiny(num_queries=QUERIES, group_detr=GROUPS, input_height=128, input_width=128))
    with torch.no_grad():  # distinct groups and a non-trivial LayerNorm affine, so the folding is tested
        for name, parameter in model.transformer.named_parameters():
            if not name.startswith("decoder."):
                parameter.add_(0.05 * torch.randn_like(parameter))
    return model.train()


def _reference_selection(transformer, memory):
    """Per group, with gradient everywhere: score all tokens, take the top k, read their features."""
    proposals, valid = encoder_proposals(
        [(SIDE, SIDE)], transformer.proposal_size, memory.dtype, memory.device
    )
    memory = memory.masked_fill(~valid[None], 0.0)
    anchors_all = proposals[None].expand(memory.shape[0], -1, -1)
    boxes, logits = [], []
    for g in range(GROUPS):
        features = transformer.enc_output_norm[g](transformer.enc_output[g](memory))
        scores = transformer.enc_out_class_embed[g](features)
        index = torch.topk(scores.max(-1)[0], QUERIES, dim=1)[1]
        selected = torch.gather(features, 1, index[..., None].expand(-1, -1, features.shape[-1]))
        anchors = torch.gather(anchors_all, 1, index[..., None].expand(-1, -1, 4))
        boxes.append(reparam_boxes(transformer.enc_out_bbox_embed[g](selected), anchors))
        logits.append(transformer.enc_out_class_embed[g](selected))
    return torch.cat(logits, 1), torch.cat(boxes, 1)


def _grads(outputs, inputs, seed=1):
    g = torch.Generator().manual_seed(seed)
    loss = sum((out * torch.randn(out.shape, generator=g)).sum() for out in outputs)
    return torch.autograd.grad(loss, inputs)


def test_batched_two_stage_selection_equals_the_per_group_reference():
    transformer = _model().transformer
    memory = torch.randn(2, SIDE * SIDE, 256, requires_grad=True)
    parameters = [p for n, p in transformer.named_parameters() if not n.startswith("decoder.")]
    _, logits, boxes = transformer.select_queries(memory, [(SIDE, SIDE)], GROUPS)
    ref_logits, ref_boxes = _reference_selection(transformer, memory)
    assert torch.allclose(logits, ref_logits, atol=1e-5) and torch.allclose(boxes, ref_boxes, atol=1e-5)
    got = _grads((logits, boxes), [memory, *parameters])
    expected = _grads((ref_logits, ref_boxes), [memory, *parameters])
    for a, b in zip(got, expected, strict=True):
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-4)


def _reference_layer(layer, tgt, query_pos, boxes, memory, shapes):
    """DecoderLayer.forward with the groups chunked apart and concatenated back (LW-DETR's way)."""
    query_key = tgt + query_pos
    attn = layer.self_attn(torch.cat(query_key.chunk(GROUPS, 1), 0), torch.cat(tgt.chunk(GROUPS, 1), 0))
    tgt = layer.norm1(tgt + torch.cat(attn.chunk(GROUPS, 0), 1))
    tgt = layer.norm2(tgt + layer.cross_attn(tgt + query_pos, boxes, memory, shapes))
    return layer.norm3(tgt + layer.linear2(F.relu(layer.linear1(tgt))))


def test_grouped_self_attention_equals_chunk_and_concatenate():
    layer = _model().transformer.decoder.layers[0]
    g = torch.Generator().manual_seed(2)
    tgt = torch.randn(2, GROUPS * QUERIES, 256, generator=g, requires_grad=True)
    query_pos = torch.randn(2, GROUPS * QUERIES, 256, generator=g)
    boxes = (torch.rand(2, GROUPS * QUERIES, 1, 4, generator=g) * 0.5 + 0.25).requires_grad_(False)
    memory = torch.randn(2, SIDE * SIDE, 256, generator=g, requires_grad=True)
    out = layer(tgt, query_pos, boxes, memory, [(SIDE, SIDE)], GROUPS)
    ref = _reference_layer(layer, tgt, query_pos, boxes, memory, [(SIDE, SIDE)])
    assert torch.allclose(out, ref, atol=1e-5)
    inputs = [tgt, memory, *layer.parameters()]
    for a, b in zip(_grads((out,), inputs), _grads((ref,), inputs), strict=True):
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-4)


def test_training_forward_reads_every_layer_and_group():
    model = _model()
    images, K = torch.randn(2, 3, 128, 128), torch.eye(3).expand(2, 3, 3).clone()
    out = model(images, K)
    assert out["pred_logits"].shape == (2, GROUPS * QUERIES, 21) and len(out["aux_outputs"]) == 2
    assert out["enc_outputs"]["pred_boxes"].shape == (2, GROUPS * QUERIES, 4)
