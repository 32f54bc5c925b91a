"""Detection and segmentation metrics for the frontends (numpy only).

- per point / per pixel: precision, recall, F1 per class; ``mF1`` over every class and
  ``2mF1`` over pipe and valve only (seed 000, table 1: background is left out because it
  never becomes an instance);
- instances: IoU of point sets and F1 at IoU >= 0.5 (PASCAL VOC, seed 000 eq. 4-5);
- boxes: mAP50 and mAP50-95 (COCO: greedy matching in score order, 101-point interpolated
  precision, every detection kept where COCO caps at 100 an image; seed 003 reports these
  from YOLO. Ultralytics integrates the same envelope with the trapezoid rule and matches by
  IoU first, so its values can differ slightly); with precision and recall at IoU 0.5 at
  the score threshold of maximum F1 per class (seed 003's P. and R.; Ultralytics picks one
  threshold for the mean F1 over classes on a smoothed curve, so expect small differences);
- binary masks: Dice and IoU (seed 001).

Empty cases follow one rule: a ratio (precision, recall, F1, Dice, IoU) whose denominator is
zero is 1.0 when there was nothing to find and nothing was reported, else 0.0. AP is 0.0 for
a class with ground truth and no detections; a class without ground truth is left out.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

SEED000_CLASSES = ("pipe", "valve")  # the classes of 2mF1


def prf_from_counts(tp: int, fp: int, fn: int) -> dict[str, float | int]:
    """Precision, recall and F1 (= 2TP / (2TP + FP + FN)) from counts."""
    precision = tp / (tp + fp) if tp + fp else (1.0 if fn == 0 else 0.0)
    recall = tp / (tp + fn) if tp + fn else (1.0 if fp == 0 else 0.0)
    denominator = 2 * tp + fp + fn
    f1 = 2 * tp / denominator if denominator else 1.0
    return {"tp": int(tp), "fp": int(fp), "fn": int(fn), "precision": precision, "recall": recall,
            "f1": f1}


def per_class_scores(
    predicted: np.ndarray,
    truth: np.ndarray,
    classes: Sequence[Hashable] | Mapping[Hashable, str],
) -> dict[str, Any]:
    """Per-point (or per-pixel: pass label images) scores of each class, with mF1 and 2mF1.

    ``predicted`` and ``truth`` are label arrays of one shape (any dtype); ``classes`` the
    label values to score, or a mapping label value -> class name (e.g. ``{1: "pipe",
    2: "valve", 0: "background"}``). ``2mF1`` is present when every class of
    :data:`SEED000_CLASSES` is among the class names.
    """
    predicted, truth = np.asarray(predicted).reshape(-1), np.asarray(truth).reshape(-1)
    if predicted.shape != truth.shape:
        raise ValueError(f"labels: {predicted.size} predictions for {truth.size} ground truths")
    names = dict(classes) if isinstance(classes, Mapping) else {c: str(c) for c in classes}
    scores: dict[str, Any] = {}
    for label, name in names.items():
        is_pred, is_true = predicted == label, truth == label
        scores[name] = prf_from_counts(
            int(np.sum(is_pred & is_true)), int(np.sum(is_pred & ~is_true)),
            int(np.sum(~is_pred & is_true)),
        )
    result: dict[str, Any] = {"classes": scores, "mF1": _mean_f1(scores, list(scores))}
    if all(c in scores for c in SEED000_CLASSES):
        result["2mF1"] = _mean_f1(scores, SEED000_CLASSES)
    return result


def _mean_f1(scores: dict[str, Any], classes: Sequence[str]) -> float:
    return float(np.mean([scores[c]["f1"] for c in classes]))


def iou_matrix(predicted_ids: np.ndarray, truth_ids: np.ndarray, background: int = -1):
    """IoU of every predicted instance with every true instance (eq. 4 of seed 000).

    ``predicted_ids`` / ``truth_ids``: an instance id per point (``background`` for none).
    Returns (predicted ids, true ids, IoU matrix).
    """
    predicted_ids = np.asarray(predicted_ids).reshape(-1)
    truth_ids = np.asarray(truth_ids).reshape(-1)
    if predicted_ids.shape != truth_ids.shape:
        raise ValueError(f"instances: {predicted_ids.size} predicted ids for {truth_ids.size} true")
    pred_labels = np.unique(predicted_ids[predicted_ids != background])
    true_labels = np.unique(truth_ids[truth_ids != background])
    pred_index = np.searchsorted(pred_labels, predicted_ids)
    true_index = np.searchsorted(true_labels, truth_ids)
    both = (predicted_ids != background) & (truth_ids != background)
    shared = np.zeros((pred_labels.size, true_labels.size))
    np.add.at(shared, (pred_index[both], true_index[both]), 1.0)
    pred_sizes = np.array([np.sum(predicted_ids == p) for p in pred_labels], dtype=float)
    true_sizes = np.array([np.sum(truth_ids == t) for t in true_labels], dtype=float)
    union = pred_sizes[:, None] + true_sizes[None, :] - shared
    return pred_labels, true_labels, np.divide(shared, union, out=np.zeros_like(shared),
                                               where=union > 0)


def instance_scores(
    predicted_ids: np.ndarray,
    predicted_class: dict[int, str],
    truth_ids: np.ndarray,
    truth_class: dict[int, str],
    iou_threshold: float = 0.5,
    background: int = -1,
) -> dict[str, Any]:
    """Instance-level IoU and precision / recall / F1 per class (seed 000, eq. 5).

    A predicted instance is a TP when it is paired (one-to-one, maximum total IoU) with a
    true instance of its class at IoU >= ``iou_threshold``; unpaired true instances are FN.
    ``iou`` per class is the mean IoU of its TP pairs; ``mIoU`` / ``mF1`` average the classes.
    """
    pred_labels, true_labels, iou = iou_matrix(predicted_ids, truth_ids, background)
    pred_cls = np.array([predicted_class[int(p)] for p in pred_labels], dtype=object)
    true_cls = np.array([truth_class[int(t)] for t in true_labels], dtype=object)
    classes = sorted(set(pred_cls) | set(true_cls))
    scores: dict[str, Any] = {}
    for name in classes:
        rows, cols = np.flatnonzero(pred_cls == name), np.flatnonzero(true_cls == name)
        sub = iou[np.ix_(rows, cols)]
        if sub.size:
            r, c = linear_sum_assignment(-sub)
            matched = sub[r, c][sub[r, c] >= iou_threshold]
        else:
            matched = np.zeros(0)
        tp = int(matched.size)
        scores[name] = {
            **prf_from_counts(tp, rows.size - tp, cols.size - tp),
            "iou": float(matched.mean()) if tp else 0.0,
        }
    return {
        "classes": scores,
        "mIoU": float(np.mean([s["iou"] for s in scores.values()])) if scores else None,
        "mF1": _mean_f1(scores, classes) if scores else None,
        "iou_threshold": iou_threshold,
    }


def dice_iou(predicted_mask: np.ndarray, true_mask: np.ndarray) -> dict[str, float]:
    """Dice ``2|A∩B| / (|A| + |B|)`` and IoU ``|A∩B| / |A∪B|`` of two binary masks."""
    a, b = np.asarray(predicted_mask, bool), np.asarray(true_mask, bool)
    if a.shape != b.shape:
        raise ValueError(f"masks: shapes differ, {a.shape} and {b.shape}")
    inter, total, union = np.sum(a & b), a.sum() + b.sum(), np.sum(a | b)
    return {
        "dice": float(2 * inter / total) if total else 1.0,
        "iou": float(inter / union) if union else 1.0,
    }


@dataclass(frozen=True)
class ImageBoxes:
    """Boxes of one image: ``boxes`` (N, 4) x1 y1 x2 y2 pixels, ``classes`` (N,), and
    ``scores`` (N,) for detections (None for ground truth)."""

    boxes: np.ndarray
    classes: np.ndarray
    scores: np.ndarray | None = None


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of x1 y1 x2 y2 boxes (COCO's continuous areas, no +1)."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    top_left = np.maximum(a[:, None, :2], b[None, :, :2])
    bottom_right = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(bottom_right - top_left, 0.0, None), axis=2)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


_RECALL_POINTS = np.linspace(0.0, 1.0, 101)
COCO_IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)


def _ranked_hits(
    detections: list[ImageBoxes], truths: list[ImageBoxes], label: Hashable, threshold: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Scores and TP flags of one class's detections over all images, best score first, and
    the number of true boxes of the class."""
    records = []  # (score, is_tp) of every detection of this class in every image
    for det, gt in zip(detections, truths, strict=True):
        d_mask, g_mask = det.classes == label, gt.classes == label
        order = np.argsort(-det.scores[d_mask], kind="stable")
        boxes, scores = det.boxes[d_mask][order], det.scores[d_mask][order]
        iou = box_iou(boxes, gt.boxes[g_mask])
        taken = np.zeros(iou.shape[1], bool)
        for i in range(len(boxes)):
            # The best still-unmatched truth at or above the threshold, as COCO's evaluate().
            candidates = np.where(~taken & (iou[i] >= threshold), iou[i], -1.0)
            j = int(np.argmax(candidates)) if candidates.size else -1
            hit = j >= 0 and candidates[j] >= 0.0
            if hit:
                taken[j] = True
            records.append((float(scores[i]), hit))
    records.sort(key=lambda r: -r[0])  # stable: keeps image order among equal scores
    n_true = sum(int(np.sum(t.classes == label)) for t in truths)
    return (np.array([r[0] for r in records]), np.array([r[1] for r in records], dtype=float),
            n_true)


def _precision_recall(hits: np.ndarray, n_true: int) -> tuple[np.ndarray, np.ndarray]:
    tp, fp = np.cumsum(hits), np.cumsum(1.0 - hits)
    return tp / (tp + fp), tp / n_true


def _average_precision(hits: np.ndarray, n_true: int) -> float:
    """COCO AP: the mean over 101 recall points of the precision envelope (0 past the end)."""
    if hits.size == 0:
        return 0.0
    precision, recall = _precision_recall(hits, n_true)
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    at = np.searchsorted(recall, _RECALL_POINTS, side="left")
    return float(np.mean(np.where(at < len(envelope), envelope[np.minimum(at, len(envelope) - 1)],
                                  0.0)))


def _best_f1(scores: np.ndarray, hits: np.ndarray, n_true: int) -> dict[str, float | None]:
    """Precision and recall at the score threshold of maximum F1."""
    if hits.size == 0:
        return {"precision": 0.0, "recall": 0.0, "f1": 0.0, "score_threshold": None}
    precision, recall = _precision_recall(hits, n_true)
    f1 = np.divide(2 * precision * recall, precision + recall,
                   out=np.zeros_like(precision), where=precision + recall > 0)
    best = int(np.argmax(f1))
    return {"precision": float(precision[best]), "recall": float(recall[best]),
            "f1": float(f1[best]), "score_threshold": float(scores[best])}


def box_map(detections: Sequence[ImageBoxes], truths: Sequence[ImageBoxes]) -> dict[str, Any]:
    """mAP50 and mAP50-95 over images (one :class:`ImageBoxes` each, same order), and per class
    the precision / recall at IoU 0.5 at the score threshold of maximum F1.

    The means run over classes with ground truth; None when no class has any.
    """
    if len(detections) != len(truths):
        raise ValueError(f"boxes: {len(detections)} detection images for {len(truths)} truths")
    for det in detections:
        if det.scores is None:
            raise ValueError("boxes: detections need scores")
    detections = [_normalised(d) for d in detections]
    truths = [_normalised(t) for t in truths]
    labels = sorted({c for t in truths for c in t.classes.tolist()}, key=str)
    per_class = {}
    for label in labels:
        ranked = [_ranked_hits(detections, truths, label, t) for t in COCO_IOU_THRESHOLDS]
        aps = [_average_precision(hits, n_true) for _, hits, n_true in ranked]
        per_class[str(label)] = {"ap50": aps[0], "ap50_95": float(np.mean(aps)),
                                 "at_best_f1": _best_f1(*ranked[0])}
    return {
        "classes": per_class,
        "mAP50": float(np.mean([c["ap50"] for c in per_class.values()])) if labels else None,
        "mAP50_95": float(np.mean([c["ap50_95"] for c in per_class.values()])) if labels else None,
    }


def _normalised(image: ImageBoxes) -> ImageBoxes:
    boxes = np.asarray(image.boxes, float).reshape(-1, 4)
    scores = None if image.scores is None else np.asarray(image.scores, float).reshape(-1)
    return ImageBoxes(boxes, np.asarray(image.classes).reshape(-1), scores)
