"""Detection metrics against hand-computed small cases and the empty edge cases."""

from __future__ import annotations

import numpy as np
import pytest

from eval.detection_metrics import (
    ImageBoxes,
    box_iou,
    box_map,
    dice_iou,
    instance_scores,
    iou_matrix,
    per_class_scores,
    prf_from_counts,
)

CLASSES = ("pipe", "valve", "background")


def test_per_point_scores_and_2mf1():
    predicted = np.array(["pipe", "pipe", "valve", "background", "valve", "background"])
    truth = np.array(["pipe", "valve", "valve", "background", "background", "background"])
    result = per_class_scores(predicted, truth, CLASSES)
    pipe, valve, background = (result["classes"][c] for c in CLASSES)
    assert (pipe["tp"], pipe["fp"], pipe["fn"]) == (1, 1, 0)
    assert pipe["f1"] == pytest.approx(2 / 3)
    assert valve["f1"] == pytest.approx(0.5)
    assert background["precision"] == 1.0
    assert background["recall"] == pytest.approx(2 / 3)
    assert background["f1"] == pytest.approx(0.8)
    assert result["mF1"] == pytest.approx((2 / 3 + 0.5 + 0.8) / 3)
    assert result["2mF1"] == pytest.approx((2 / 3 + 0.5) / 2)


def test_per_pixel_label_images():
    truth = np.zeros((4, 4), int)
    truth[1:3, 1:3] = 1  # 4 pipe pixels
    predicted = np.zeros((4, 4), int)
    predicted[1:3, 1:4] = 1  # 6 pipe pixels, 4 of them right
    result = per_class_scores(predicted, truth, [1])
    assert result["classes"]["1"]["precision"] == pytest.approx(4 / 6)
    assert result["classes"]["1"]["recall"] == 1.0
    assert "2mF1" not in result  # pipe and valve are not both scored
    named = per_class_scores(predicted, truth, {1: "pipe", 2: "valve", 0: "background"})
    assert named["classes"]["valve"]["f1"] == 1.0  # no valve anywhere: nothing missed
    assert named["2mF1"] == pytest.approx((named["classes"]["pipe"]["f1"] + 1.0) / 2)
    with pytest.raises(ValueError, match="3 predictions for 16"):
        per_class_scores(np.zeros(3), truth, [1])


def test_prf_empty_conventions():
    assert prf_from_counts(0, 0, 0)["f1"] == 1.0  # nothing to find, nothing reported
    assert prf_from_counts(0, 0, 3)["precision"] == 0.0
    assert prf_from_counts(0, 2, 0)["recall"] == 0.0


def test_instances_pascal_threshold():
    predicted = np.array([0, 0, 0, 0, 1, 1, -1, 2, 2, 2])
    truth = np.array([5, 5, 5, -1, 6, 6, 6, -1, -1, 7])
    pred_ids, true_ids, iou = iou_matrix(predicted, truth)
    assert pred_ids.tolist() == [0, 1, 2] and true_ids.tolist() == [5, 6, 7]
    assert iou[0, 0] == pytest.approx(3 / 4)
    assert iou[1, 1] == pytest.approx(2 / 3)
    assert iou[2, 2] == pytest.approx(1 / 3)
    result = instance_scores(
        predicted, {0: "pipe", 1: "valve", 2: "pipe"}, truth, {5: "pipe", 6: "valve", 7: "pipe"}
    )
    pipe, valve = result["classes"]["pipe"], result["classes"]["valve"]
    assert (pipe["tp"], pipe["fp"], pipe["fn"]) == (1, 1, 1)  # IoU 1/3 < 0.5
    assert pipe["iou"] == pytest.approx(0.75)
    assert valve["f1"] == 1.0 and valve["iou"] == pytest.approx(2 / 3)
    assert result["mIoU"] == pytest.approx((0.75 + 2 / 3) / 2)
    assert result["mF1"] == pytest.approx(0.75)


def test_instances_class_must_agree_and_empty():
    ids = np.array([0, 0, 1, 1])
    result = instance_scores(ids, {0: "pipe", 1: "pipe"}, ids, {0: "pipe", 1: "valve"})
    assert result["classes"]["valve"]["fn"] == 1
    assert result["classes"]["pipe"]["fp"] == 1
    empty = instance_scores(np.full(4, -1), {}, ids, {0: "pipe", 1: "pipe"})
    assert empty["classes"]["pipe"]["recall"] == 0.0
    nothing = instance_scores(np.full(4, -1), {}, np.full(4, -1), {})
    assert nothing == {"classes": {}, "mIoU": None, "mF1": None, "iou_threshold": 0.5}


def test_dice_iou():
    assert dice_iou(np.array([1, 1, 0, 0]), np.array([1, 0, 1, 0])) == pytest.approx(
        {"dice": 0.5, "iou": 1 / 3}
    )
    assert dice_iou(np.zeros((3, 3)), np.zeros((3, 3))) == {"dice": 1.0, "iou": 1.0}
    assert dice_iou(np.zeros(3), np.ones(3)) == {"dice": 0.0, "iou": 0.0}


def _truth():
    return ImageBoxes(np.array([[0, 0, 10, 10], [20, 20, 30, 30]]), np.array(["hole", "hole"]))


def test_box_iou():
    iou = box_iou(np.array([[0, 0, 10, 10]]), np.array([[5, 0, 15, 10], [20, 20, 30, 30]]))
    assert iou[0].tolist() == pytest.approx([50 / 150, 0.0])


def test_map_hand_computed():
    detections = ImageBoxes(
        np.array([[0, 0, 10, 10], [50, 50, 60, 60], [20, 20, 30, 35]]),
        np.array(["hole"] * 3),
        np.array([0.9, 0.8, 0.7]),
    )
    result = box_map([detections], [_truth()])
    # IoU 0.5: TP FP TP -> envelope 1 up to recall 0.5 (51 points), 2/3 after (50 points).
    ap50 = (51 + 50 * 2 / 3) / 101
    # The third box has IoU 2/3: a TP at 0.50-0.65 (4 thresholds), FP at 0.70-0.95 (6).
    ap50_95 = (4 * ap50 + 6 * 51 / 101) / 10
    assert result["classes"]["hole"]["ap50"] == pytest.approx(ap50)
    assert result["mAP50"] == pytest.approx(ap50)
    assert result["mAP50_95"] == pytest.approx(ap50_95)
    # F1 after each detection: 2/3, 1/2, 4/5: best with all three kept.
    assert result["classes"]["hole"]["at_best_f1"] == pytest.approx(
        {"precision": 2 / 3, "recall": 1.0, "f1": 0.8, "score_threshold": 0.7}
    )


def test_map_images_do_not_mix_and_edge_cases():
    box = np.array([[0, 0, 10, 10]])
    hole = np.array(["hole"])
    none = ImageBoxes(np.zeros((0, 4)), np.array([], dtype=str), np.zeros(0))
    # A perfect box in the wrong image matches nothing.
    crossed = box_map(
        [none, ImageBoxes(box, hole, np.array([0.9]))],
        [ImageBoxes(box, hole), ImageBoxes(np.zeros((0, 4)), np.array([], dtype=str))],
    )
    assert crossed["mAP50"] == 0.0
    assert box_map([none], [_truth()])["mAP50"] == 0.0  # no predictions
    no_truth = box_map([ImageBoxes(box, hole, np.array([0.9]))], [ImageBoxes(np.zeros((0, 4)), [])])
    assert no_truth == {"classes": {}, "mAP50": None, "mAP50_95": None}
    perfect = box_map([ImageBoxes(_truth().boxes, _truth().classes, np.ones(2))], [_truth()])
    assert perfect["mAP50_95"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="need scores"):
        box_map([_truth()], [_truth()])
