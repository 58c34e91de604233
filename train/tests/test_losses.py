"""The stage-1 / stage-2 losses against brute force and hand formulas."""

import itertools
import math

import torch

from fourd_torch.losses import (
    NO_OBJECT_WEIGHT, bce_cost, dice_cost, head_losses, hungarian, pseudo_feature_loss, segments, tam_loss,
)


def test_hungarian_is_optimal_against_brute_force():
    g = torch.Generator().manual_seed(3)
    for t, s in [(3, 3), (4, 2), (5, 3), (6, 1), (4, 4)]:
        for _ in range(5):
            cost = torch.rand(t, s, generator=g, dtype=torch.float64)
            qi, si = hungarian(cost)
            assert sorted(si.tolist()) == list(range(s)) and len(set(qi.tolist())) == s
            got = float(cost[qi, si].sum())
            best = min(sum(float(cost[p[j], j]) for j in range(s)) for p in itertools.permutations(range(t), s))
            assert abs(got - best) < 1e-12


def test_bce_and_dice_costs_match_hand_formulas():
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(3, 7, generator=g, dtype=torch.float64)
    tgt = (torch.rand(2, 7, generator=g) > 0.5).to(torch.float64)
    bce, dice = bce_cost(logits, tgt), dice_cost(logits, tgt)
    for q in range(3):
        for s in range(2):
            p = [1 / (1 + math.exp(-float(x))) for x in logits[q]]
            t = tgt[s].tolist()
            want = -sum(ti * math.log(pi) + (1 - ti) * math.log(1 - pi) for pi, ti in zip(p, t)) / 7
            assert abs(float(bce[q, s]) - want) < 1e-12
            inter = sum(pi * ti for pi, ti in zip(p, t))
            want_d = 1 - (2 * inter + 1) / (sum(p) + sum(t) + 1)
            assert abs(float(dice[q, s]) - want_d) < 1e-12


def test_segments_things_by_instance_stuff_by_class():
    cls = torch.tensor([3, 3, 3, 6, 10, 10, 12, -1, 3])
    inst = torch.tensor([5, 5, 7, 2, 0, 0, 0, 0, 0])
    seg = segments(cls, inst, num_things=10)
    assert seg.cls.tolist() == [3, 3, 6, 10, 12]
    assert seg.inst.tolist() == [5, 7, 2, 0, 0]
    assert seg.masks[0].tolist() == [True, True] + [False] * 7
    assert seg.masks[3].nonzero().flatten().tolist() == [4, 5]
    # ignore points and thing points without an instance are out of the mask losses
    assert seg.valid.tolist() == [True] * 7 + [False, False]


def test_segments_drop_instances_below_min_points_from_the_targets():
    cls = torch.tensor([3, 3, 3, 6, 10, 10, 12, -1, 3])
    inst = torch.tensor([5, 5, 7, 2, 0, 0, 0, 0, 0])
    seg = segments(cls, inst, num_things=10, min_points=2)
    # instances (3, 7) and (6, 2) have one point each: no segment, and
    # their points leave the mask losses; stuff segments are never dropped
    assert seg.cls.tolist() == [3, 10, 12]
    assert seg.inst.tolist() == [5, 0, 0]
    assert seg.valid.tolist() == [True, True, False, False, True, True, True, False, False]
    assert segments(cls, inst, 10, min_points=1).cls.tolist() == [3, 3, 6, 10, 12]


def test_head_losses_small_for_the_right_answer_and_weighted_no_object():
    cls = torch.tensor([3, 3, 11, 11, 11, 13])
    inst = torch.tensor([1, 1, 0, 0, 0, 0])
    seg = segments(cls, inst, 10)
    c = 16
    good_m = torch.full((6, 4), -20.0)
    good_c = torch.full((4, c + 1), -20.0)
    good_c[:, c] = 20.0
    for q, s in zip([2, 0, 3], range(3)):  # segments: car 1, road, terrain
        good_m[seg.masks[s], q] = 20.0
        good_c[q] = -20.0
        good_c[q, seg.cls[s]] = 20.0
    h = head_losses(good_c, good_m, seg, c)
    assert float(h["cls"]) < 1e-6 and float(h["ce"]) < 1e-6 and float(h["dice"]) < 1e-6
    # all-zero logits: class CE = log(C + 1) for each query, weighted mean
    h0 = head_losses(torch.zeros(4, c + 1), torch.zeros(6, 4), seg, c)
    assert abs(float(h0["cls"]) - math.log(c + 1)) < 1e-5
    assert abs(float(h0["ce"]) - math.log(2)) < 1e-6
    # no-object weight: one matched query wrong class, others right no-object
    logits = torch.zeros(4, c + 1)
    logits[:, c] = 5.0
    one = segments(torch.tensor([3, 3]), torch.tensor([1, 1]), 10)
    h1 = head_losses(logits, torch.zeros(2, 4), one, c)
    l_obj = -torch.log_softmax(logits[0], 0)[3]
    l_no = -torch.log_softmax(logits[0], 0)[c]
    want = (l_obj + 3 * NO_OBJECT_WEIGHT * l_no) / (1 + 3 * NO_OBJECT_WEIGHT)
    assert abs(float(h1["cls"]) - float(want)) < 1e-6


def test_pseudo_feature_loss_trains_only_the_pseudo_branch():
    fused = torch.randn(5, 4, requires_grad=True)
    pseudo = torch.randn(5, 4, requires_grad=True)
    loss = pseudo_feature_loss([fused, fused[:0]], [pseudo, pseudo[:0]])
    assert abs(float(loss.detach()) - float(((fused - pseudo) ** 2).mean().detach())) < 1e-6
    loss.backward()
    assert fused.grad is None and pseudo.grad.abs().sum() > 0
    assert pseudo_feature_loss([], []) is None


def test_tam_loss_is_bce():
    x = torch.tensor([2.0, -1.0, 0.5])
    y = torch.tensor([1.0, 0.0, 0.0])
    want = -(math.log(1 / (1 + math.exp(-2))) + math.log(1 - 1 / (1 + math.exp(1))) + math.log(1 - 1 / (1 + math.exp(-0.5)))) / 3
    assert abs(float(tam_loss(x, y)) - want) < 1e-6
