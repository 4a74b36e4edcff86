"""The random forest of the detector file: the trees walked for many windows at once (level by
level, or node by node for tens of thousands), one window through Python source generated from
the file's numbers (nested ``if``), and early settling of a window's class.

Every path sums the leaves' class values tree by tree in tree order, as scikit-learn does, so all
give the same floats. The features come transposed, FT (H + d + c, n) float32, one window per
column: [h_{P+1} | X_T | context].

numpy and the standard library only: never import torch, sklearn, pandas, pyarrow or anything
of ``pipeline`` here (this package runs alone on the vehicle).
"""

from __future__ import annotations

import math

import numpy as np

_MAX_SOURCE_DEPTH = 90     # CPython's tokenizer allows 100 indentation levels
_SMALL_BATCH = 16          # up to this many windows, the batch forest runs the generated Python


def _compile_forest(feat: list, thr: list, left: list, right: list, offsets: list, leaf_row: list,
                    leaf_value: list, n_classes: int, max_depth: int):
    """A Python function ``forest(f) -> [C floats]``: the sum over trees of the leaf's class values
    for one feature list f (H + d floats).

    Each tree becomes nested ``if x<i> <= threshold:`` blocks in generated source (``x<i>`` a local
    holding ``f[i]``): plain Python
    comparisons on a list run the forest several times faster than walking node arrays. Only
    integers and floats (``repr`` round-trips exactly) are written into the source, never text
    from the file. Trees deeper than the tokenizer's indentation limit are walked as nested tuples
    instead. Either way the sum runs tree by tree in tree order over the non-zero values, which
    gives exactly the floats of the batch path (``x + 0.0 == x``)."""
    if max_depth >= _MAX_SOURCE_DEPTH:
        return _tuple_forest(feat, thr, left, right, offsets, leaf_row, leaf_value, n_classes)
    acc = [f"a{c}" for c in range(n_classes)]
    used = sorted({feat[n] for n in range(len(feat)) if left[n] != -1})
    lines = ["def forest(f):", "    " + " = ".join(acc) + " = 0.0"]
    if used:  # the features the trees compare, as local names (faster than indexing f each time)
        lines.append("    " + ", ".join(f"x{i}" for i in used) + ", = " + ", ".join(f"f[{i}]" for i in used) + ",")
    for t in range(len(offsets) - 1):
        o = offsets[t]
        todo = [("node", 0, 1)]                                # pre-order: if, left subtree, else, right
        while todo:
            kind, j, ind = todo.pop()
            pad = "    " * ind
            if kind == "else":
                lines.append(pad + "else:")
                continue
            n = o + j
            if left[n] == -1:
                adds = [f"a{c} += {v!r}" for c, v in enumerate(leaf_value[leaf_row[n]]) if v != 0.0]
                lines.append(pad + ("; ".join(adds) if adds else "pass"))
            else:
                lines.append(f"{pad}if x{feat[n]} <= {thr[n]!r}:")
                todo += [("node", right[n], ind + 1), ("else", 0, ind), ("node", left[n], ind + 1)]
    lines.append("    return [" + ", ".join(acc) + "]")
    namespace: dict = {}
    exec(compile("\n".join(lines), "<hexfdi forest>", "exec"), {"__builtins__": {}}, namespace)
    return namespace["forest"]


def _tuple_forest(feat: list, thr: list, left: list, right: list, offsets: list, leaf_row: list,
                  leaf_value: list, n_classes: int):
    """The same function as :func:`_compile_forest` by walking nested tuples: an internal node is
    (feature, threshold, left, right), a leaf (-1, 0.0, ((class column, value), ...), None)."""
    roots = []
    for t in range(len(offsets) - 1):
        o = offsets[t]
        nodes: list = [None] * (offsets[t + 1] - o)
        for j in range(len(nodes) - 1, -1, -1):                # children follow their parents
            n = o + j
            if left[n] == -1:
                nodes[j] = (-1, 0.0, tuple((k, v) for k, v in enumerate(leaf_value[leaf_row[n]]) if v != 0.0), None)
            else:
                nodes[j] = (feat[n], thr[n], nodes[left[n]], nodes[right[n]])
        roots.append(nodes[0])

    def forest(f):
        acc = [0.0] * n_classes
        for node in roots:
            fi, th, le, ri = node
            while fi >= 0:
                fi, th, le, ri = le if f[fi] <= th else ri
            for c, v in le:
                acc[c] += v
        return acc
    return forest


def _tree_leaves(tree: tuple, flat: np.ndarray, base: np.ndarray, node: np.ndarray) -> np.ndarray:
    """Leaf rows (into forest_leaf_value) that one tree sends each window to, level by level.

    tree: (child, feature, threshold, leaf_row) in the breadth-first layout of :class:`Forest`
    (siblings adjacent, a leaf points to itself with threshold +inf); flat: the features of all
    windows, flattened; base (m,): where each window's features start in flat; node (m,): scratch.
    All windows descend one level per step (``child = left + (x > threshold)``); every 4 levels the
    ones that reached a leaf drop out, so the work follows the mean leaf depth. Few numpy calls
    per level: the walk for batches of up to a few thousand windows (:func:`_tree_leaves_split`
    for more)."""
    child, feat, thr, leaf_row = tree
    node.fill(0)
    rows, cur = np.arange(len(base), dtype=np.intp), node[:]
    level = 0
    while rows.size:
        x = flat[base + feat[cur]]
        cur = child[cur] + (x > thr[cur])
        level += 1
        if level % 4 == 0 or level >= len(child):
            node[rows] = cur
            keep = thr[cur] != np.inf
            rows, base, cur = rows[keep], base[keep], cur[keep]
    return leaf_row[node]


def _tree_leaves_split(tree: tuple, FT: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    """Leaf rows of one tree for the windows ``rows`` (sorted), node by node: ``out[rows]`` is set.

    tree: (child, feature, threshold, leaf_row) as Python lists (the layout of
    :func:`_tree_leaves`); FT (H + d + c, n): the features transposed, one contiguous row per feature.
    Each internal node splits the (sorted) windows that reached it into its two children with one
    gather and two ``np.compress`` (about 3 ns a window each), so a window costs its path's length
    and no per-level index arithmetic; the per-node overhead (a few microseconds, some 250 nodes a
    tree) is why this walk is for tens of thousands of windows and :func:`_tree_leaves` for fewer."""
    child, feat, thr, leaf_row = tree
    take, compress, inf = np.take, np.compress, math.inf
    stack = [(0, rows)]
    pop, push = stack.pop, stack.append
    while stack:
        node, ix = pop()
        t = thr[node]
        if t == inf:
            out[ix] = leaf_row[node]
            continue
        right = take(FT[feat[node]], ix) > t
        c = child[node]
        left = compress(~right, ix)
        if left.size:
            push((c, left))
        if left.size < ix.size:
            push((c + 1, compress(right, ix)))


_SPLIT_WALK_MIN = 16384     # from this many windows a tree is walked node by node (_tree_leaves_split)


def _round_down_f32(t: np.ndarray) -> np.ndarray:
    """Largest float32 <= t: for a float32 x, ``x <= t`` exactly when ``x <= _round_down_f32(t)``."""
    t32 = t.astype(np.float32)
    up = t32.astype(np.float64) > t
    t32[up] = np.nextafter(t32[up], np.float32(-np.inf))
    return t32


class Forest:
    """The forest of a checked detector file (:func:`~hexfdi_runtime.detector_file.check_arrays`),
    prepared for batches and for one window.

    For batches each tree is renumbered breadth-first so that the children of a node are adjacent
    (right = left + 1), a leaf points to itself with threshold +inf; one level of the walk is then
    child = left[node] + (x > threshold[node]) for every window at once. Thresholds are rounded
    down to float32 (:func:`_round_down_f32`), so the float32 features compare exactly as with
    the float64 thresholds. For one window, :attr:`one` is Python source generated from the
    arrays (nested ifs, one block per tree adding its leaf's non-zero class values, in tree
    order), compiled on first use. Only integers and floats (repr round-trips exactly) are
    written into it, never text read from the file, so loading still executes nothing that the
    file holds."""

    def __init__(self, a: dict[str, np.ndarray], n_classes: int):
        self.n_classes = n_classes
        no = a["forest_node_offsets"].astype(np.int64)
        lo = a["forest_leaf_offsets"].astype(np.int64)
        self.n_trees = T = len(no) - 1
        self.n_tree_nodes = int(no[-1])
        self.n_leaves = int(lo[-1])
        left = a["forest_children_left"].astype(np.int64)
        right = a["forest_children_right"].astype(np.int64)
        feat = a["forest_feature"].astype(np.int64)
        thr = a["forest_threshold"].astype(np.float64)
        is_leaf = left == -1
        leaf_row = np.cumsum(is_leaf) - 1                          # node -> its row in forest_leaf_value
        thr32 = _round_down_f32(np.where(is_leaf, 0.0, thr))
        self.leaf_value = np.ascontiguousarray(a["forest_leaf_value"], dtype=np.float64)
        self.leaf_value_T = np.ascontiguousarray(self.leaf_value.T)       # (C, leaves), for settle
        # early settling needs every leaf to add at most 1 to a class (scikit-learn's are fractions)
        self.votes_bounded = bool(np.all(self.leaf_value <= 1.0 + 1e-12))
        self.trees = []
        for t in range(T):
            o = int(no[t])
            order = [0]                                             # breadth-first, tree-local old ids
            for old in order:                                       # (the list grows while it is read)
                if left[o + old] != -1:
                    order += [int(left[o + old]), int(right[o + old])]
            order = np.asarray(order, np.int64)
            new_id = np.empty(len(order), np.int64)
            new_id[order] = np.arange(len(order))
            g = o + order                                           # global old id of each new node
            leaf = is_leaf[g]
            child = np.where(leaf, np.arange(len(order)), new_id[np.where(leaf, 0, left[g])])
            self.trees.append((child.astype(np.intp), np.where(leaf, 0, feat[g]).astype(np.intp),
                               np.where(leaf, np.float32(np.inf), thr32[g]).astype(np.float32),
                               np.where(leaf, leaf_row[g], -1).astype(np.intp)))
        depth = np.zeros(self.n_tree_nodes, np.int64)
        g_left = np.where(is_leaf, 0, left + np.repeat(no[:-1], np.diff(no)))
        g_right = np.where(is_leaf, 0, right + np.repeat(no[:-1], np.diff(no)))
        level, frontier = 0, no[:-1][~is_leaf[no[:-1]]]
        while frontier.size:                                         # one level of all trees at a time
            level += 1
            children = np.concatenate([g_left[frontier], g_right[frontier]])
            depth[children] = level
            frontier = children[~is_leaf[children]]
        self._tree_lists = None                       # the trees as Python lists, for _tree_leaves_split
        self.tree_max_depth = np.maximum.reduceat(depth, no[:-1]).astype(np.int64)
        self.tree_mean_depth = (a["forest_mean_depth"].astype(np.float64) if "forest_mean_depth" in a
                                and a["forest_mean_depth"].shape == (T,) else None)
        self._src = (feat.tolist(), thr.tolist(), left.tolist(), right.tolist(), no.tolist(),
                     leaf_row.tolist(), self.leaf_value.tolist(), self.n_classes, int(self.tree_max_depth.max()))
        self._one = None

    @property
    def one(self):
        """The one-window forest ``one(f) -> [C floats]``, the sum of the leaves' class values for
        a feature list f (:func:`_compile_forest`), compiled on first use (about 0.2 s)."""
        if self._one is None:
            self._one = _compile_forest(*self._src)
        return self._one

    def leaf_walk(self, FT: np.ndarray):
        """``leaves(t, rows)``: the leaf rows that tree t sends the windows ``rows`` (sorted column
        indices into the features FT (H + d + c, n) float32) to: node by node
        (:func:`_tree_leaves_split`) for tens of thousands of windows, level by level
        (:func:`_tree_leaves`, on a row-major copy made once) for fewer. Both give the same leaves."""
        nf, n = FT.shape
        rowmajor: list = []                               # [flat features, scratch], made on first use
        out = np.empty(n, np.intp)

        def leaves(t: int, rows: np.ndarray) -> np.ndarray:
            if len(rows) >= _SPLIT_WALK_MIN:
                if self._tree_lists is None:
                    self._tree_lists = [tuple(a.tolist() for a in tree) for tree in self.trees]
                _tree_leaves_split(self._tree_lists[t], FT, rows, out)
                return out if len(rows) == n else out[rows]
            if not rowmajor:
                rowmajor.extend([np.ascontiguousarray(FT.T).ravel(), np.empty(n, np.intp)])
            flat, node = rowmajor
            return _tree_leaves(self.trees[t], flat, rows * nf, node[:len(rows)])

        return leaves

    def proba(self, FT: np.ndarray, small: bool = True) -> np.ndarray:
        """Mean leaf distribution (n, C) of the features FT (H + d + c, n) float32 (one window a column).

        Tree by tree (:meth:`leaf_walk`), each window's leaf is found and its class values added;
        leaf values are summed in tree order, as scikit-learn does, then divided by the number of
        trees. Up to ``_SMALL_BATCH`` windows (with ``small``) the generated one-window forest
        does the same sums."""
        n = FT.shape[1]
        if small and n <= _SMALL_BATCH:  # a few windows: the generated Python forest, same sums
            return np.array([self.one(f) for f in FT.T.tolist()], np.float64).reshape(n, self.n_classes) \
                / self.n_trees
        leaves, rows = self.leaf_walk(FT), np.arange(n, dtype=np.intp)
        proba = np.zeros((n, self.n_classes), np.float64)
        for t in range(self.n_trees):
            proba += np.take(self.leaf_value, leaves(t, rows), axis=0)
        proba /= self.n_trees
        return proba

    def settle(self, FT: np.ndarray, min_probability: float) -> tuple[np.ndarray, np.ndarray]:
        """The forest's class for each window of FT (H + d + c, n), stopping early for the windows
        whose class can no longer change: (column index (n,), probability (n,)).

        A leaf adds at most 1 to a class's vote, so after t of T trees a window whose leading class
        leads the second by more than T - t is settled; it is settled for the alarm rule too when
        its final probability is known to be on one side of ``min_probability`` (votes / T is a
        lower bound, (votes + T - t) / T an upper one). The class is the exact argmax of the full
        forest; the probability is exact for windows that went through all trees and a lower
        bound (on the same side of ``min_probability``) for the others."""
        n = FT.shape[1]
        T, C = self.n_trees, self.n_classes
        leaves = self.leaf_walk(FT)
        k_out, p_out = np.empty(n, np.intp), np.empty(n, np.float64)
        rows = np.arange(n, dtype=np.intp)               # the windows still unsettled
        acc = np.zeros((C, n), np.float64)               # their votes, class-major (contiguous rows)
        top, nxt, scratch = np.empty(n), np.empty(n), np.empty(n)

        def finish(sel: np.ndarray, votes: np.ndarray) -> None:   # votes (C, len(sel)) -> outputs
            k = np.argmax(votes, axis=0)
            k_out[sel] = k
            p_out[sel] = np.take_along_axis(votes, k[None], axis=0)[0] / T

        for t in range(T):
            acc += np.take(self.leaf_value_T, leaves(t, rows), axis=1)
            left = T - t - 1
            if left and C > 1 and self.votes_bounded and 2 * (t + 1) > T:
                m = len(rows)
                a, b, s = top[:m], nxt[:m], scratch[:m]              # the two largest votes
                np.maximum(acc[0], acc[1], out=a)
                np.minimum(acc[0], acc[1], out=b)
                for row in acc[2:]:
                    np.maximum(b, np.minimum(a, row, out=s), out=b)
                    np.maximum(a, row, out=a)
                settled = a - b > left + 1e-9
                if min_probability > 0.0:
                    settled &= (a / T >= min_probability) | ((a + left) / T < min_probability - 1e-12)
                if settled.any():
                    finish(rows[settled], acc[:, settled])
                    keep = ~settled
                    rows, acc = np.compress(keep, rows), np.compress(keep, acc, axis=1)
                    if not rows.size:
                        break
        if rows.size:
            finish(rows, acc)
        return k_out, p_out
