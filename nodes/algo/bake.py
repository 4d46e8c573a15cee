"""Baking a rig's deformation into linear blend skinning plus morph targets (glTF, UsdSkel).

What an engine plays back (glTF 2.0, and UsdSkel's ``classicLinear`` skinning with blend
shapes) for vertex ``i`` at frame ``f``::

    y_i(f) = A_i(f) (p_i + sum_k a_k(f) d_ik),   A_i(f) = sum_n w_in M_{j_in}(f)

with ``p`` the bind points (bind space), ``d_k`` the morph targets (bind space), ``a(f)`` the
weights of frame ``f`` and ``M_j(f) = world_j(f) @ inverse_bind_j`` the skinning matrices. The
bake runs it backwards: each frame's correction ``c_i(f) = A_i(f)^-1 y_i(f) - p_i`` (in bind
space, so that the skinning carries it) holds everything the engine's LBS does not do (the
resculptors and any other deformer, and DQS minus LBS where the rig skins with DQS), and the
targets and weights are the least-squares fit of rank #K to the #F by 3#V matrix of
corrections: its truncated singular value decomposition, which by the Eckart-Young theorem is
the best rank-#K approximation (smallest sum of squared bind-space errors) with weights free
per frame. (A centred PCA spends one target on the mean and is never better; measured in
``benchmarks/bench_bake.py``.) Each target is scaled so that its weights span [-1, 1] with the
largest weight positive, as engines expect weights of about unit size.

The fit is in bind space; what a viewer sees is ``A_i(f)`` times the bind-space error. LBS
matrices blend rotations and only shrink, so the world-space error is at most the bind-space
one except where a joint scales up.

Memory: the fit needs all frames, so the corrections of every frame are kept (float32,
#F by #V by 3: 4 MB for 100 frames of 3,000 vertices, 1.2 GB for 1,000 frames of 100k); the
Gram matrix (#F by #F) is accumulated in float64 over column blocks, so no float64 copy of
them is made.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Columns of the corrections per block when the Gram matrix is accumulated.
_BLOCK = 1 << 16


def blend_skinning_matrices(skinning_matrices, indices, weights) -> np.ndarray:
    """#V by 3 by 4 blended LBS matrices ``A_i = sum_n w_in M_{j_in}`` (their top three rows).

    ``skinning_matrices``: #J by 4 by 4 (``world_j @ inverse_bind_j``); ``indices``,
    ``weights``: #V by N influences.
    """
    matrices = np.asarray(skinning_matrices, dtype=np.float64)[:, :3, :]
    weights = np.asarray(weights, dtype=np.float64)
    blended = np.zeros((len(weights), 3, 4))
    for n in range(weights.shape[1]):  # a few influences, not vertices
        blended += weights[:, n, None, None] * matrices[np.asarray(indices)[:, n]]
    return blended


def bind_space_corrections(points, bind_points, blended) -> np.ndarray:
    """#V by 3 corrections ``A_i^-1 y_i - p_i`` in bind space.

    ``points``: #V by 3 deformed points ``y`` (world space); ``bind_points``: #V by 3 ``p``;
    ``blended``: #V by 3 by 4 from :func:`blend_skinning_matrices`. Where ``A_i`` is singular
    (a blend of opposite rotations, LBS's candy wrapper at 180 degrees) its pseudo-inverse gives
    the smallest correction that the engine's skinning can show.
    """
    points = np.asarray(points, dtype=np.float64)
    linear, translation = blended[:, :, :3], blended[:, :, 3]
    target = points - translation
    determinant = np.linalg.det(linear)
    scale = np.maximum(np.abs(linear).max(axis=(1, 2)), 1e-300) ** 3
    singular = np.abs(determinant) <= 1e-9 * scale
    local = np.empty_like(points)
    regular = ~singular
    if regular.any():
        local[regular] = np.linalg.solve(linear[regular], target[regular][..., None])[..., 0]
    if singular.any():
        local[singular] = np.einsum("vij,vj->vi", np.linalg.pinv(linear[singular]), target[singular])
    return local - np.asarray(bind_points, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class MorphFit:
    """#K morph targets fitted to #F frames of corrections.

    - ``targets``: #K by #V by 3 displacements (bind space), float64.
    - ``weights``: #F by #K weights, each column spanning [-1, 1] (0 for a target the
      corrections do not need).
    - ``singular_values``: the #F singular values of the corrections, largest first (the
      residual of a rank-#K fit is the root sum of squares of those after the #K-th).
    """

    targets: np.ndarray
    weights: np.ndarray
    singular_values: np.ndarray

    def reconstruct(self, frame_index: int) -> np.ndarray:
        """#V by 3 fitted correction of frame ``frame_index`` (``sum_k a_k d_k``)."""
        return np.tensordot(self.weights[frame_index], self.targets, axes=1)


def gram_matrix(corrections) -> np.ndarray:
    """#F by #F ``C C^T`` of #F by #V by 3 corrections, in float64, block by block."""
    flat = np.asarray(corrections).reshape(len(corrections), -1)
    gram = np.zeros((len(flat), len(flat)))
    for start in range(0, flat.shape[1], _BLOCK):
        block = flat[:, start:start + _BLOCK].astype(np.float64)
        gram += block @ block.T
    return gram


def fit_morph_targets(corrections, count: int) -> MorphFit:
    """The best rank-``count`` fit (least squares) of #F by #V by 3 ``corrections``:
    truncated SVD through the eigen-decomposition of the Gram matrix (see the module
    docstring). ``count`` must be between 1 and #F."""
    corrections = np.asarray(corrections)
    frames = len(corrections)
    if not 1 <= count <= frames:
        raise ValueError(f"cannot fit {count} morph targets to {frames} frames: give between 1 and {frames}")
    eigenvalues, vectors = np.linalg.eigh(gram_matrix(corrections))
    order = np.argsort(eigenvalues)[::-1]
    eigenvalues, vectors = np.maximum(eigenvalues[order], 0.0), vectors[:, order]
    singular = np.sqrt(eigenvalues)
    flat = corrections.reshape(frames, -1)
    kept = singular[:count] > 1e-12 * max(singular[0], 1e-300)
    directions = vectors[:, :count] * kept                                # #F by #K, unit columns
    targets = np.zeros((count, flat.shape[1]))
    for start in range(0, flat.shape[1], _BLOCK):
        targets[:, start:start + _BLOCK] = directions.T @ flat[:, start:start + _BLOCK].astype(np.float64)
    targets /= np.where(kept, singular[:count], 1.0)[:, None]             # rows of V^T
    weights = directions * singular[:count]                               # columns of U Sigma
    peak = np.abs(weights).max(axis=0)
    sign = np.sign(weights[np.abs(weights).argmax(axis=0), np.arange(count)])
    scale = np.where(peak > 0.0, peak * np.where(sign == 0.0, 1.0, sign), 1.0)
    return MorphFit((targets * scale[:, None]).reshape(count, -1, 3), weights / scale, singular)


def fit_deltas(values_minus_base, weights) -> np.ndarray:
    """#K by #V by 3 deltas ``D`` minimizing ``sum_f |v_f - sum_k a_k(f) D_k|^2`` for fixed
    #F by #K ``weights`` (how morph target normals follow the positions' fit).

    ``values_minus_base``: an iterable of #F arrays #V by 3 (each frame's value minus the base),
    consumed once, so the frames need not be held together.
    """
    weights = np.asarray(weights, dtype=np.float64)
    solve = np.linalg.pinv(weights)                                      # #K by #F
    deltas = None
    for frame, value in enumerate(values_minus_base):
        term = solve[:, frame, None, None] * np.asarray(value, dtype=np.float64)[None]
        deltas = term if deltas is None else deltas + term
    return deltas


def morphed_points(bind_points, targets, frame_weights) -> np.ndarray:
    """#V by 3 ``p + sum_k a_k d_k`` for #K ``frame_weights``."""
    return np.asarray(bind_points, dtype=np.float64) + np.tensordot(np.asarray(frame_weights, dtype=np.float64),
                                                                    np.asarray(targets, dtype=np.float64), axes=1)
