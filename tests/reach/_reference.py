"""An independent, literal re-implementation of the paper's reachability code (sisl/VerifyGAN, model_check.jl
and tree_utils.jl): a kd-tree of leaves, ``get_overlapping_nodes``, value iteration for P1 and
``forward_reach`` for P2. Slow loops on purpose; only for small dyadic grids, where the tree's midpoint splits
equal the linspace edges."""

from __future__ import annotations

import numpy as np

from verigan.reach.dynamics import control_step


class Node:
    def __init__(self, lower, upper):
        self.lower, self.upper = np.array(lower, float), np.array(upper, float)
        self.dim = self.split = self.left = self.right = None
        self.index = None  # leaf id

    def is_leaf(self):
        return self.left is None


def build(lower, upper, min_widths):
    """Split every dimension wider than ``min_widths`` at its midpoint, recursively (create_tree)."""
    root = Node(lower, upper)
    stack = [root]
    leaves = []
    while stack:
        node = stack.pop()
        widths = node.upper - node.lower
        dims = [d for d in range(2) if widths[d] > min_widths[d] * (1 + 1e-9)]
        if not dims:
            node.index = len(leaves)
            leaves.append(node)
            continue
        split_node(node, dims[0])
        stack.extend([node.left, node.right])
    return root, leaves


def split_node(node, dim):
    mid = (node.lower[dim] + node.upper[dim]) / 2
    node.dim, node.split = dim, mid
    lu = node.upper.copy()
    lu[dim] = mid
    rl = node.lower.copy()
    rl[dim] = mid
    node.left, node.right = Node(node.lower, lu), Node(rl, node.upper)


def overlapping(node, lbs, ubs, out):
    if node.is_leaf():
        out.append(node)
    elif node.split > ubs[node.dim]:
        overlapping(node.left, lbs, ubs, out)
    elif node.split < lbs[node.dim]:
        overlapping(node.right, lbs, ubs, out)
    else:
        overlapping(node.left, lbs, ubs, out)
        overlapping(node.right, lbs, ubs, out)
    return out


def reachable_cell(leaf, phi_min, phi_max):
    plo, tlo = control_step(np.float64(leaf.lower[0]), np.float64(leaf.lower[1]), np.float64(phi_min))
    phi_, thi = control_step(np.float64(leaf.upper[0]), np.float64(leaf.upper[1]), np.float64(phi_max))
    return np.array([plo, tlo]), np.array([phi_, thi])


def successors(root, leaves, phi_min, phi_max):
    """Leaf index -> sorted successor leaf indices (phi indexed by leaf index)."""
    out = {}
    for leaf in leaves:
        lbs, ubs = reachable_cell(leaf, phi_min[leaf.index], phi_max[leaf.index])
        out[leaf.index] = sorted({n.index for n in overlapping(root, lbs, ubs, [])})
    return out


def model_check(leaves, succ):
    """Value iteration with γ = 1 from the failure labels until nothing changes (model_check!)."""
    prob = np.array([1.0 if (lf.lower[0] < -10 or lf.upper[0] > 10) else 0.0 for lf in leaves])
    failure = prob == 1.0
    while True:
        residual = 0.0
        for lf in leaves:
            if failure[lf.index]:
                continue
            new = max(prob[j] for j in succ[lf.index])
            residual = max(residual, abs(new - prob[lf.index]))
            prob[lf.index] = new
        if residual == 0.0:
            return prob == 0.0


def forward_reach(succ, initial, max_iter):
    trees = [initial.copy()]
    for _ in range(max_iter):
        nxt = np.zeros_like(initial)
        for i in np.flatnonzero(trees[-1]):
            nxt[succ[i]] = True
        converged = np.array_equal(trees[-1], nxt)
        trees.append(nxt)
        if converged:
            break
    return trees
