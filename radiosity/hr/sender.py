"""Sender codes: one int64 names who sends light to a link's receiver or to a gather point.

``code >= 0`` is element ``code`` of the :class:`~radiosity.hr.elements.Elements`; ``code < 0``
is cluster node ``-1 - code`` of the :class:`~radiosity.hr.cluster.ClusterTree`. A tree's leaf
node stands for its root patch, so it is named by the patch's element code (:func:`tree_code`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["node_code", "code_node", "tree_code", "root_code"]


def node_code(node):
    """Sender code(s) of cluster node(s) ``node`` (int or int array)."""
    return -1 - node


def code_node(code):
    """Cluster node(s) of sender code(s) ``code < 0`` (the inverse of :func:`node_code`)."""
    return -1 - code


def tree_code(tree, node):
    """Sender codes of tree nodes ``node`` (array): a leaf node its patch, else the node."""
    return np.where(tree.left[node] < 0, tree.patch[node], -1 - node)


def root_code(tree):
    """Sender code of the whole tree (its root node, or its only patch)."""
    return tree.patch[0] if tree.left[0] < 0 else -1
