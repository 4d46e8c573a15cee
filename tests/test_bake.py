"""The bake's math: bind-space corrections through the inverse of each frame's LBS, the rank-K
fit against numpy's SVD, the normals' delta fit, and the playback model they serve."""
import numpy as np
import pytest

from nodes.algo import bake
from nodes.algo.bake import (bind_space_corrections, blend_skinning_matrices, fit_deltas, fit_morph_targets,
                             morphed_points)
from nodes.algo.skinning import skin_points_lbs_reference
from nodes.algo.transforms import euler_to_quat, trs_to_matrix

RNG = np.random.default_rng(21)


def random_skin(vertices=300, joints=5, influences=3):
    matrices = trs_to_matrix(RNG.normal(size=(joints, 3)), euler_to_quat(RNG.uniform(-60, 60, size=(joints, 3))),
                             RNG.uniform(0.8, 1.2, size=(joints, 3)))
    indices = np.stack([RNG.permutation(joints)[:influences] for _ in range(vertices)])
    weights = RNG.random((vertices, influences)) + 0.05
    return matrices, indices, weights / weights.sum(axis=1, keepdims=True)


def test_blended_matrices_give_linear_blend_skinning():
    matrices, indices, weights = random_skin()
    points = RNG.normal(size=(300, 3))
    blended = blend_skinning_matrices(matrices, indices, weights)
    by_blend = np.einsum("vij,vj->vi", blended[:, :, :3], points) + blended[:, :, 3]
    assert np.abs(by_blend - skin_points_lbs_reference(points, matrices, indices, weights)).max() < 1e-12


def test_skinning_the_corrected_bind_points_gives_the_deformed_points_back():
    matrices, indices, weights = random_skin()
    bind = RNG.normal(size=(300, 3))
    deformed = RNG.normal(size=(300, 3)) * 2.0          # anything: a DQS result, a resculpted one
    correction = bind_space_corrections(deformed, bind, blend_skinning_matrices(matrices, indices, weights))
    played = skin_points_lbs_reference(bind + correction, matrices, indices, weights)
    assert np.abs(played - deformed).max() < 1e-10


def test_a_singular_blend_gets_the_smallest_correction_lbs_can_show():
    flat = np.tile(np.eye(4), (2, 1, 1))
    flat[1, :3, :3] = np.diag([-1.0, -1.0, 1.0])          # 180 degrees about z against the identity
    indices, weights = np.array([[0, 1]]), np.array([[0.5, 0.5]])   # blends to a matrix of rank 1
    blended = blend_skinning_matrices(flat, indices, weights)
    correction = bind_space_corrections(np.array([[1.0, 2.0, 3.0]]), np.zeros((1, 3)), blended)
    assert np.all(np.isfinite(correction))
    assert np.allclose(correction, [[0.0, 0.0, 3.0]])     # x and y cannot move under this blend


@pytest.mark.parametrize("count", [1, 3, 6])
def test_the_fit_is_numpys_truncated_svd(count):
    frames = RNG.normal(size=(12, 3)) @ RNG.normal(size=(3, 40 * 3)) + 0.01 * RNG.normal(size=(12, 120))
    corrections = frames.reshape(12, 40, 3)
    fit = fit_morph_targets(corrections.astype(np.float32), count)
    u, sigma, vt = np.linalg.svd(corrections.reshape(12, -1).astype(np.float32).astype(np.float64),
                                 full_matrices=False)
    reference = (u[:, :count] * sigma[:count]) @ vt[:count]
    ours = np.stack([fit.reconstruct(f) for f in range(12)]).reshape(12, -1)
    assert np.abs(ours - reference).max() < 1e-8 * np.abs(reference).max()
    assert np.allclose(fit.singular_values, sigma, rtol=1e-8, atol=1e-10 * sigma[0])
    residual = np.linalg.norm(ours - corrections.reshape(12, -1))
    assert np.isclose(residual, np.sqrt(np.sum(sigma[count:] ** 2)), rtol=1e-5)
    assert np.allclose(np.abs(fit.weights).max(axis=0), 1.0)
    assert np.all(fit.weights[np.abs(fit.weights).argmax(axis=0), np.arange(count)] > 0.0)


def test_data_of_low_rank_is_fitted_exactly_and_extra_targets_stay_zero():
    shapes = RNG.normal(size=(2, 50, 3))
    weights = RNG.normal(size=(9, 2))
    corrections = np.tensordot(weights, shapes, axes=1)
    fit = fit_morph_targets(corrections, 4)
    assert np.abs(np.stack([fit.reconstruct(f) for f in range(9)]) - corrections).max() < 1e-10
    assert np.abs(fit.targets[2:]).max() < 1e-6 * np.abs(fit.targets[:2]).max()


def test_the_gram_matrix_is_the_same_block_by_block(monkeypatch):
    corrections = RNG.normal(size=(7, 100, 3)).astype(np.float32)
    whole = fit_morph_targets(corrections, 3)
    monkeypatch.setattr(bake, "_BLOCK", 17)
    blocks = fit_morph_targets(corrections, 3)
    assert np.allclose(whole.targets, blocks.targets, atol=1e-10) and np.allclose(whole.weights, blocks.weights)


@pytest.mark.parametrize("count", [0, 8])
def test_a_count_outside_one_to_the_frames_is_refused(count):
    with pytest.raises(ValueError, match=f"cannot fit {count} morph targets to 7 frames: give between 1 and 7"):
        fit_morph_targets(np.zeros((7, 10, 3)), count)


def test_error_falls_as_targets_are_added():
    phase = np.linspace(0.0, 2.0 * np.pi, 30)
    grid = np.linspace(0.0, 1.0, 60)
    wave = np.sin(4.0 * grid[None, :] + phase[:, None]) ** 3        # rank 4, and its square rank 7
    corrections = np.stack([wave, np.zeros_like(wave), 0.5 * wave ** 2], axis=-1)
    squared, largest = [], []
    for count in (1, 2, 4, 8, 11):
        fit = fit_morph_targets(corrections, count)
        residual = np.stack([fit.reconstruct(f) for f in range(30)]) - corrections
        squared.append(np.sum(residual ** 2))
        largest.append(np.abs(residual).max())
    assert all(b <= a + 1e-12 for a, b in zip(squared, squared[1:]))     # what least squares promises
    assert largest[-2] < 0.2 * largest[0] and largest[-1] < 1e-9 * largest[0]


def test_deltas_linear_in_the_weights_are_recovered_from_a_stream_of_frames():
    weights = RNG.normal(size=(10, 3))
    deltas = RNG.normal(size=(3, 20, 3))
    frames = (np.tensordot(w, deltas, axes=1) for w in weights)   # a generator: one frame at a time
    assert np.abs(fit_deltas(frames, weights) - deltas).max() < 1e-10


def test_morphed_points_add_the_weighted_targets():
    bind, targets = RNG.normal(size=(5, 3)), RNG.normal(size=(2, 5, 3))
    assert np.allclose(morphed_points(bind, targets, [0.5, -2.0]), bind + 0.5 * targets[0] - 2.0 * targets[1])
