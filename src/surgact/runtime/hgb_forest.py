"""A fitted binary HistGradientBoostingClassifier's trees as flat arrays: P(class 1) of one row
in a dozen numpy calls, the value ``predict_proba`` gives, bit for bit.

``predict_proba`` of one row validates it, then walks the trees one Cython call each (an OpenMP
region each: 200 calls for 200 trees), about 1.3 ms on a quiet core. :class:`FlatForest`
compares every split of every tree at once and finds each tree's exit leaf from bit masks of
its leaves (leaves numbered left to right; a split whose test fails, ``x > threshold``, rules
out the leaves of its left subtree, and the exit leaf is the first leaf not ruled out: the
leaves before it all lie left of a failed split on its path). The leaf values are summed in tree
order from the baseline, as scikit-learn's ``_raw_predict`` adds them (a sequential float64
sum), and the binomial loss's inverse link (``scipy.special.expit``) gives the probability.

The trees are reachable only through the classifier's private attributes (``_predictors``, each
a ``TreePredictor`` with its ``nodes`` record array, and ``_baseline_prediction``; scikit-learn
1.3 to 1.9 keep them so). :func:`flat_forest` therefore checks their layout and then itself
against ``predict_proba`` on probe rows, and gives the reason instead of a forest when anything
differs; the caller then calls ``predict_proba``. A row holding a NaN (a missing value, which a
split sends left or right by its own rule) is not taken: :meth:`FlatForest.probability` gives
None for it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.special import expit

MAX_LEAVES = 64  # leaves of one tree: one bit each in a uint64 mask (fewer: a smaller one)
BITS = (np.uint8, np.uint16, np.uint32, np.uint64)
NODE_FIELDS = ("value", "feature_idx", "num_threshold", "left", "right", "is_leaf")
PROBE_ROWS = 64


class FlatForest:
    """The trees of a binary HGB classifier as flat arrays (:func:`flat_forest` builds it)."""

    def __init__(
        self,
        feature: np.ndarray,
        threshold: np.ndarray,
        left_leaves: np.ndarray,
        starts: np.ndarray,
        first_leaf: np.ndarray,
        values: np.ndarray,
        baseline: float,
        n_features: int,
    ) -> None:
        self.feature = feature  # [S] intp: the feature each split reads (all trees', in order)
        self.threshold = threshold  # [S] float64: left when x <= threshold
        # float32 x > threshold exactly when x > the largest float32 <= threshold
        below = threshold.astype(np.float32)
        self.threshold32 = np.where(below > threshold, np.nextafter(below, -np.inf), below)
        self.left_leaves = left_leaves  # [S] uint8/16/32/64: bits of the leaves left of a split
        self.starts = starts  # [T] intp: each tree's first split in the flat arrays
        self.first_leaf = first_leaf  # [T] intp: each tree's first leaf in values, less 1
        self.values = values  # [L] float64: every tree's leaf values, tree by tree
        self.n_features = int(n_features)
        n_splits, n_trees = len(feature), len(starts)
        bits = left_leaves.dtype
        self._one = bits.type(1)
        self._x = np.zeros(n_splits, np.float32)
        self._fails = np.zeros(n_splits, bool)
        self._out = np.zeros(n_splits, bits)
        self._removed = np.zeros(n_trees, bits)
        self._next = np.zeros(n_trees, bits)
        self._count = np.zeros(n_trees, np.uint8)
        self._leaf = np.zeros(n_trees, np.intp)
        self._sum = np.zeros(n_trees + 1, np.float64)  # [baseline, each tree's leaf value]
        self._sum[0] = baseline
        self._acc = np.zeros(n_trees + 1, np.float64)

    def probability(self, row: np.ndarray) -> float | None:
        """P(class 1) of one float32 row ``[n_features]`` (the values check_array casts to
        float64 for predict_proba, exactly), None for another dtype or a row holding a NaN (a
        missing value): the caller asks the classifier."""
        if row.dtype != np.float32 or math.isnan(np.add.reduce(row)):  # (+inf and -inf too)
            return None
        row.take(self.feature, out=self._x)
        np.greater(self._x, self.threshold32, out=self._fails)
        np.multiply(self.left_leaves, self._fails, out=self._out)
        np.bitwise_or.reduceat(self._out, self.starts, out=self._removed)
        # the ruled-out leaves hold the exit leaf's predecessors: r ^ (r + 1) has bits 0..exit
        np.add(self._removed, self._one, out=self._next)
        np.bitwise_xor(self._removed, self._next, out=self._next)
        np.bitwise_count(self._next, out=self._count)
        np.add(self._count, self.first_leaf, out=self._leaf)
        self.values.take(self._leaf, out=self._sum[1:])
        np.cumsum(self._sum, out=self._acc)  # ((baseline + v0) + v1) + ...: _raw_predict's order
        return float(expit(self._acc[-1:])[0])


def _tree_arrays(nodes: np.ndarray) -> tuple[list, list, list, list]:
    """One tree's splits (feature, threshold, bits of the leaves on their left) and its leaf
    values left to right."""
    is_leaf, left, right = (nodes[k].tolist() for k in ("is_leaf", "left", "right"))
    visited, stack, leaves = [], [0], []
    while stack:  # depth first, left before right: leaves numbered left to right
        i = stack.pop()
        visited.append(i)
        if is_leaf[i]:
            leaves.append(i)
        else:
            stack += [right[i], left[i]]
    bits = {leaf: 1 << k for k, leaf in enumerate(leaves)}
    for i in reversed(visited):  # children before their parent
        if not is_leaf[i]:
            bits[i] = bits[left[i]] | bits[right[i]]
    splits = [i for i in visited if not is_leaf[i]]
    if not splits:  # a single leaf: one split that never fails, nothing on its left
        return [0], [math.inf], [0], [float(nodes["value"][0])]
    return (
        [int(nodes["feature_idx"][i]) for i in splits],
        [float(nodes["num_threshold"][i]) for i in splits],
        [bits[left[i]] for i in splits],
        [float(nodes["value"][i]) for i in leaves],
    )


def _layout(classifier: Any) -> str | None:
    """Why the classifier's trees cannot be flattened, None when they can."""
    predictors = getattr(classifier, "_predictors", None)
    baseline = getattr(classifier, "_baseline_prediction", None)
    if predictors is None or baseline is None:
        return "no _predictors / _baseline_prediction (another scikit-learn layout)"
    if len(getattr(classifier, "classes_", ())) != 2 or classifier.n_trees_per_iteration_ != 1:
        return "not a binary classifier"
    if np.shape(baseline) != (1, 1):
        return f"a baseline of shape {np.shape(baseline)}"
    if getattr(classifier, "is_categorical_", None) is not None and np.any(
        classifier.is_categorical_
    ):
        return "categorical features"
    for trees in predictors:
        if len(trees) != 1:
            return "more than one tree per iteration"
        nodes = getattr(trees[0], "nodes", None)
        names = getattr(getattr(nodes, "dtype", None), "names", None) or ()
        if any(f not in names for f in NODE_FIELDS):
            return f"tree nodes without the fields {NODE_FIELDS}"
        if "is_categorical" in names and np.any(nodes["is_categorical"]):
            return "categorical splits"
        if int(np.sum(nodes["is_leaf"])) > MAX_LEAVES:
            return f"a tree of more than {MAX_LEAVES} leaves"
    return None


def probe_rows(forest: FlatForest, n: int = PROBE_ROWS, seed: int = 0) -> np.ndarray:
    """Rows ``[n, n_features]`` (float32, as the stream's) whose values are the splits' own
    thresholds, one float32 step either side or beyond them all: every split is tested at its
    edge in some row."""
    rng = np.random.default_rng(seed)
    rows = np.zeros((n, forest.n_features), np.float32)
    for f in range(forest.n_features):
        cuts = forest.threshold[(forest.feature == f) & np.isfinite(forest.threshold)]
        if len(cuts) == 0:
            rows[:, f] = rng.standard_normal(n)
            continue
        at = cuts[rng.integers(0, len(cuts), n)].astype(np.float32)
        step = rng.integers(-1, 2, n)
        rows[:, f] = np.where(step < 0, np.nextafter(at, -np.inf), at)
        rows[:, f] = np.where(step > 0, np.nextafter(at, np.inf), rows[:, f])
    finite = forest.threshold[np.isfinite(forest.threshold)]
    if len(finite):  # rows below and above every threshold
        low, high = finite.min(), finite.max()
        rows[: n // 8] = low - 1.0 - abs(low)
        rows[n // 8 : n // 4] = high + 1.0 + abs(high)
    return rows


def flat_forest(classifier: Any) -> tuple[FlatForest | None, str | None]:
    """The classifier's trees flattened (and the reason None, or None and the reason): a fitted
    binary ``HistGradientBoostingClassifier`` without categorical features whose flattened
    trees give ``predict_proba``'s values, bit for bit, on :func:`probe_rows`."""
    reason = _layout(classifier)
    if reason is not None:
        return None, reason
    feature, threshold, left, values, starts, first, n_leaves = [], [], [], [], [], [], 1
    for (tree,) in classifier._predictors:
        f, t, lb, v = _tree_arrays(tree.nodes)
        n_leaves = max(n_leaves, len(v))  # the exit leaf's bit must fit in the mask
        starts.append(len(feature))
        first.append(len(values) - 1)  # + the exit leaf's count of bits 0..exit (>= 1)
        feature += f
        threshold += t
        left += lb
        values += v
    forest = FlatForest(
        np.asarray(feature, np.intp),
        np.asarray(threshold, np.float64),
        np.asarray(left, next(t for t in BITS if n_leaves <= np.iinfo(t).bits)),
        np.asarray(starts, np.intp),
        np.asarray(first, np.intp),
        np.asarray(values, np.float64),
        float(np.asarray(classifier._baseline_prediction)[0, 0]),
        int(classifier.n_features_in_),
    )
    rows = probe_rows(forest)
    expected = classifier.predict_proba(rows)[:, 1]
    got = np.asarray([forest.probability(r) for r in rows], np.float64)
    if not np.array_equal(got, expected):
        worst = float(np.max(np.abs(got - expected)))
        return None, f"the flattened trees differ from predict_proba on probe rows (by {worst})"
    return forest, None
